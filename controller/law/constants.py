"""Radii and other constants derived once from :class:`LawParams`.

Besides the paper's radii ``a_i, a_r, a_t`` the law uses three of its own (errata §5):

``a_c = a_r + h_t/2``
    the stiffness cut-off: beyond ``a_r`` the applied stiffness is blended to exactly zero
    at ``‖δx‖ = a_c`` (the paper's ``k_p`` only tends to ``p·k1``). The blend is a function
    of ``‖δx‖`` alone, so the restoring force keeps a potential and passivity holds.
``a_g = a_r + 3h_t/4``
    start of the region gate: over the last quarter of TS-SR, ``a_g ≤ ‖Δx‖ ≤ a_t``, the
    restoring force is blended to zero as a function of ``‖Δx‖``; in SS-SR it is zero
    whatever ``δx`` is. Because ``a_g > a_c``, the gate and the cut-off do not overlap
    while ``δx ≈ Δx``.
``ρ1, ρ2``
    where the restoring force ``k_p(ρ)·ρ`` crosses ``force_limit``; around and between them
    the applied stiffness is the smooth cap of :mod:`controller.law.stiffness` (never above
    ``min(k_p, force_limit/ρ)``, C² across the band where ``k_p·ρ`` nears ``force_limit``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from controller.law.errors import ParameterError


class RadiiParams(Protocol):
    """What :func:`derive` reads of a parameter set (:class:`~controller.law.LawParams`)."""

    @property
    def a_h(self) -> float: ...
    @property
    def a(self) -> float: ...
    @property
    def k1(self) -> float: ...
    @property
    def p(self) -> float: ...
    @property
    def h_t(self) -> float: ...
    @property
    def force_limit(self) -> float: ...
    @property
    def a_r_reading(self) -> str: ...


@dataclass(frozen=True)
class LawConstants:
    """Derived radii (m) and force-cap interval of one parameter set."""

    a_h: float
    a_i: float
    a_r: float
    a_t: float
    a_r_paper: float
    a_r_exact: float
    a_c: float
    a_g: float
    cap: tuple[float, float] | None


def exact_threshold_root(p: float) -> float:
    """The root ``v ∈ (0, 1/3)`` of ``v (1 − v)² = p`` (needs ``0 < p < 4/27``)."""
    if not (math.isfinite(p) and 0.0 < p < 4.0 / 27.0):
        raise ParameterError("p", p, 0.0, 4.0 / 27.0, "")
    lo, hi = 0.0, 1.0 / 3.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid * (1.0 - mid) ** 2 < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-17:
            break
    return 0.5 * (lo + hi)


def _force(rho: float, a_h: float, a: float, k1: float) -> float:
    if rho <= a_h:
        return 0.0
    v = math.exp(-a * (rho * rho - a_h * a_h))
    return k1 * (1.0 - v) ** 2 * v * rho


def _bisect(fn: Callable[[float], float], lo: float, hi: float) -> float:
    """A sign change of ``fn`` in ``[lo, hi]``, to machine precision."""
    lo_sign = fn(lo) < 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if (fn(mid) < 0.0) == lo_sign:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def force_cap_interval(
    a_h: float, a: float, k1: float, force_limit: float, far: float
) -> tuple[float, float] | None:
    """Radii ``ρ1 < ρ2`` between which ``k_p(ρ)ρ > force_limit``, or ``None``.

    The force ``k_p(ρ)ρ`` rises from 0 at ``a_h`` to one maximum and decays; its peak is
    located by a golden-section search on ``[a_h, far]``.
    """
    for name, value in (("a_h", a_h), ("a", a), ("k1", k1), ("force_limit", force_limit)):
        if not math.isfinite(value):
            raise ParameterError.nonfinite(name, value)
    if not math.isfinite(far):
        raise ParameterError.nonfinite("far", far)
    lo, hi = a_h, far
    g = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(200):
        c, d = hi - g * (hi - lo), lo + g * (hi - lo)
        if _force(c, a_h, a, k1) > _force(d, a_h, a, k1):
            hi = d
        else:
            lo = c
    peak = 0.5 * (lo + hi)
    if _force(peak, a_h, a, k1) <= force_limit:
        return None

    def excess(rho: float) -> float:
        return _force(rho, a_h, a, k1) - force_limit

    rho1 = _bisect(excess, a_h, peak)
    rho2 = _bisect(excess, peak, 10.0 * far + 10.0)
    return rho1, rho2


def derive(params: RadiiParams) -> LawConstants:
    """All derived constants of ``params``."""
    a_h, a = params.a_h, params.a
    a_i = math.sqrt(a_h * a_h + math.log(3.0) / a)
    a_r_paper = math.sqrt(a_h * a_h + math.log(1.0 / params.p) / a)
    a_r_exact = math.sqrt(a_h * a_h + math.log(1.0 / exact_threshold_root(params.p)) / a)
    a_r = a_r_paper if params.a_r_reading == "paper" else a_r_exact
    a_t = a_r + params.h_t
    cap = force_cap_interval(a_h, a, params.k1, params.force_limit, far=a_r + params.h_t)
    return LawConstants(
        a_h=a_h,
        a_i=a_i,
        a_r=a_r,
        a_t=a_t,
        a_r_paper=a_r_paper,
        a_r_exact=a_r_exact,
        a_c=a_r + 0.5 * params.h_t,
        a_g=a_r + 0.75 * params.h_t,
        cap=cap,
    )
