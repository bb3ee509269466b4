"""Position-dependent stiffness ``k_p`` (eq. 9), the stiffness the law applies, and their
potentials.

With ``v = exp(−a(ρ² − a_h²))`` the paper's stiffness is ``k_p = k1 (1 − v)² v`` for
``ρ > a_h`` and 0 inside; its potential ``P_t = k1/(6a) · max(0, 1 − v)³`` has gradient
``k_p δx``. The law applies ``k_c(ρ) = G(ρ) · F·φ(k_p(ρ)ρ/F)/ρ`` with ``F = force_limit``:

- ``φ`` is a C³ conservative smooth minimum of ``u = k_p ρ/F`` and 1 over the band
  ``1 − δ ≤ u ≤ 1 + δ`` (``δ = CAP_BAND``): ``φ(u) = u`` below it, 1 above it and
  ``φ(u) = u − 2δ I(t)`` inside, ``t = (u − 1 + δ)/(2δ)``, ``I(t) = ∫₀ᵗ S = t⁶ − 3t⁵ + 5t⁴/2``
  (``S`` the quintic smoothstep). ``φ' = 1 − S(t) ∈ [0, 1]``, so ``φ(u) ≤ min(u, 1)``:
  the spring force ``k_c ρ`` never exceeds ``F`` and ``k_c ≤ k_p``. ``δ = 0`` is the hard
  ``min(k_p, F/ρ)`` of the first version, whose ρ-derivative jumps at the cap points.
- ``G`` blends from 1 at ``a_r`` to 0 at ``a_c`` (see :mod:`controller.law.constants`).

``k_c`` equals ``k_p`` in H-DR and R-DR wherever ``k_p ρ ≤ (1 − δ)F``, is exactly zero
beyond ``a_c``, and is still the gradient of a potential ``P_c(ρ) = ∫₀^ρ k_c(σ) σ dσ``.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.law.checks import MAX_SQUARE, finite_array, finite_scalar
from controller.law.params import LawParams, ParameterError
from controller.law.smoothstep import falling_blend

#: Relative half-width ``δ`` of the force-cap band: the cap is smoothed where the paper's
#: spring force ``k_p ρ`` lies within ``(1 ± δ)·force_limit``.
CAP_BAND = 0.5

# 16-point Gauss-Legendre nodes and weights on [-1, 1] for the non-closed-form parts of P_c.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(16)


def stiffness(r: ArrayLike, params: LawParams) -> float | NDArray[np.float64]:
    """The paper's ``k_p`` in N/m at ``r = ‖δx‖`` (m); a float for a scalar ``r``."""
    rr = finite_array("r", r)
    v = np.exp(np.minimum(0.0, -params.a * (rr * rr - params.a_h**2)))  # 1 inside H-DR
    k = np.where(rr > params.a_h, params.k1 * (1.0 - v) ** 2 * v, 0.0)
    return float(k) if k.ndim == 0 else k


def stiffness_z(z: float, params: LawParams) -> tuple[float, float]:
    """``k_p`` and ``dk_p/d(ρ²)`` at ``z = ρ²`` (N/m, N/m³)."""
    z = finite_scalar("z", z, MAX_SQUARE)
    if z <= params.a_h**2:
        return 0.0, 0.0
    v = math.exp(-params.a * (z - params.a_h**2))
    return (
        params.k1 * (1.0 - v) ** 2 * v,
        -params.a * params.k1 * v * (1.0 - v) * (1.0 - 3.0 * v),
    )


def paper_potential(r: ArrayLike, params: LawParams) -> float | NDArray[np.float64]:
    """``P_t = k1/(6a) · max(0, f_p)³`` in J at ``r = ‖δx‖`` (m)."""
    rr = finite_array("r", r)
    fp = 1.0 - np.exp(np.minimum(0.0, -params.a * (rr * rr - params.a_h**2)))
    out = params.k1 / (6.0 * params.a) * fp**3
    return float(out) if out.ndim == 0 else out


def _check_band(band: object) -> float:
    value = finite_scalar("band", band)
    if not 0.0 <= value < 1.0:
        raise ParameterError("band", value, 0.0, 1.0, "")
    return value


def cap_smooth(
    k: float, dk: float, z: float, force_limit: float, band: float
) -> tuple[float, float]:
    """The capped stiffness ``F·φ(kρ/F)/ρ`` and its ``d/dz`` from ``k``, ``dk = dk/dz`` at
    ``z = ρ² > 0`` (N/m, N/m³), ``F = force_limit`` (N), relative band ``δ = band``."""
    rho = math.sqrt(z)
    u = k * rho / force_limit
    if u <= 1.0 - band:
        return k, dk
    if u >= 1.0 + band:
        return force_limit / rho, -0.5 * force_limit / (rho * z)
    t = (u - 1.0 + band) / (2.0 * band)
    t3 = t * t * t
    s = t3 * (10.0 + t * (-15.0 + 6.0 * t))
    phi = min(1.0, u - 2.0 * band * t3 * t * (2.5 + t * (-3.0 + t)))
    # dφ/dz = (1 − S) du/dz with du/dz = (dk + k/(2z))·ρ/F.
    return (
        force_limit * phi / rho,
        (1.0 - s) * (dk + 0.5 * k / z) - 0.5 * force_limit * phi / (rho * z),
    )


def applied_stiffness_z(z: float, params: LawParams, band: float = CAP_BAND) -> tuple[float, float]:
    """The applied stiffness ``k_c`` and ``dk_c/d(ρ²)`` at ``z = ρ² = ‖δx‖²`` (N/m, N/m³);
    ``band`` is the cap band ``δ`` (0: the hard ``min``)."""
    z = finite_scalar("z", z, MAX_SQUARE)
    band = _check_band(band)
    c = params._derived
    if z >= c.a_c * c.a_c:
        return 0.0, 0.0
    k, dk = stiffness_z(z, params)
    if k > 0.0:
        k, dk = cap_smooth(k, dk, z, params.force_limit, band)
    if z > c.a_r * c.a_r:
        g, dg, _ = falling_blend(z, c.a_r * c.a_r, c.a_c * c.a_c)
        k, dk = g * k, dg * k + g * dk
    return k, dk


def applied_stiffness(
    r: ArrayLike, params: LawParams, band: float = CAP_BAND
) -> float | NDArray[np.float64]:
    """``k_c`` in N/m at ``r = ‖δx‖`` (m); a float for a scalar ``r``."""
    rr = finite_array("r", r)
    band = _check_band(band)
    out = np.vectorize(lambda x: applied_stiffness_z(float(x) ** 2, params, band)[0])(rr)
    return float(out) if np.ndim(out) == 0 else np.asarray(out, dtype=float)


def cap_band_radii(params: LawParams, band: float = CAP_BAND) -> tuple[float, ...]:
    """Radii (m) where the paper's spring force ``k_p ρ`` crosses ``(1 − δ)F`` and
    ``(1 + δ)F``, in increasing order: ``()`` (no cap), two (the peak lies inside the band:
    one band) or four (band, plateau at ``F``, band)."""
    band = _check_band(band)
    return _band_radii(params, band)


def _spring_force(rho: float, params: LawParams) -> float:
    """The paper's spring force ``k_p(ρ)·ρ`` in N."""
    if rho <= params.a_h:
        return 0.0
    v = math.exp(-params.a * (rho * rho - params.a_h**2))
    return params.k1 * (1.0 - v) ** 2 * v * rho


def _crossing(params: LawParams, level: float, lo: float, hi: float) -> float:
    """The radius in ``[lo, hi]`` where ``k_p ρ`` crosses ``level`` (N), by bisection."""
    below = _spring_force(lo, params) < level
    while hi - lo > 4e-16 * hi:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if (_spring_force(mid, params) < level) == below:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@lru_cache(maxsize=256)
def _band_radii(params: LawParams, band: float) -> tuple[float, ...]:
    # k_p ρ rises from 0 at a_h to one maximum and decays: golden-section search for it.
    lo, hi = params.a_h, params._derived.a_r + params.h_t
    g = (math.sqrt(5.0) - 1.0) / 2.0
    while hi - lo > 1e-15 * hi:
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        if _spring_force(c, params) > _spring_force(d, params):
            hi = d
        else:
            lo = c
    peak = 0.5 * (lo + hi)
    top = _spring_force(peak, params)
    far = 10.0 * (params._derived.a_r + params.h_t) + 10.0
    out: list[float] = []
    for level in ((1.0 - band) * params.force_limit, (1.0 + band) * params.force_limit):
        if top > level:
            out += [_crossing(params, level, params.a_h, peak), _crossing(params, level, peak, far)]
    return tuple(sorted(out))


def potential(
    r: ArrayLike, params: LawParams, band: float = CAP_BAND
) -> float | NDArray[np.float64]:
    """``P_c(r) = ∫₀^r k_c(σ) σ dσ`` in J: the potential of the applied restoring force."""
    rr = finite_array("r", r)
    band = _check_band(band)
    out = np.vectorize(lambda x: _potential_scalar(float(x), params, band))(rr)
    return float(out) if np.ndim(out) == 0 else np.asarray(out, dtype=float)


# A segment of [a_h, a_c] on which the restoring force has one form: the paper's spring
# (closed form P_t), the plateau at force_limit, or anything else (band, blend: quadrature).
_SPRING, _PLATEAU, _QUADRATURE = 0, 1, 2


def _segment_kind(lo: float, hi: float, params: LawParams, band: float) -> int:
    mid = 0.5 * (lo + hi)
    if hi > params._derived.a_r:
        return _QUADRATURE
    u = float(stiffness(mid, params)) * mid / params.force_limit
    if u <= 1.0 - band:
        return _SPRING
    if u >= 1.0 + band:
        return _PLATEAU
    return _QUADRATURE


def _segment_integral(lo: float, hi: float, kind: int, params: LawParams, band: float) -> float:
    """``∫_lo^hi k_c(σ) σ dσ`` (J) on one segment."""
    if hi <= lo:
        return 0.0
    if kind == _SPRING:
        return float(paper_potential(hi, params)) - float(paper_potential(lo, params))
    if kind == _PLATEAU:
        return params.force_limit * (hi - lo)
    nodes = 0.5 * (hi - lo) * _GL_NODES + 0.5 * (hi + lo)
    values = [applied_stiffness_z(float(x) ** 2, params, band)[0] * float(x) for x in nodes]
    return 0.5 * (hi - lo) * float(_GL_WEIGHTS @ np.array(values))


@lru_cache(maxsize=256)
def _potential_table(
    params: LawParams, band: float
) -> tuple[tuple[float, ...], tuple[int, ...], tuple[float, ...]]:
    """Knots of ``[a_h, a_c]``, the kind of each segment, and ``P_c`` at each knot: computed
    once per parameter set (pure; cached)."""
    c = params._derived
    inner = [x for x in (*_band_radii(params, band), c.a_r) if params.a_h < x < c.a_c]
    knots = (params.a_h, *sorted(inner), c.a_c)
    segments = tuple(itertools.pairwise(knots))
    kinds = tuple(_segment_kind(lo, hi, params, band) for lo, hi in segments)
    total = [0.0]
    for (lo, hi), kind in zip(segments, kinds, strict=True):
        total.append(total[-1] + _segment_integral(lo, hi, kind, params, band))
    return knots, kinds, tuple(total)


def _potential_scalar(r: float, params: LawParams, band: float = CAP_BAND) -> float:
    rho = min(abs(r), params._derived.a_c)
    if rho <= params.a_h:
        return 0.0
    knots, kinds, total = _potential_table(params, band)
    i = min(int(np.searchsorted(knots, rho, side="right")) - 1, len(kinds) - 1)
    return total[i] + _segment_integral(knots[i], rho, kinds[i], params, band)
