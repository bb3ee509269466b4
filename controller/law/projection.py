"""Parameter projection: the adaptive estimate ``θ̂`` stays physically plausible.

The plain update ``θ̂⁺ = θ̂ − dt L Yᵀ s`` (eq. 5) has no memory of physics: friction and
sensor noise that the model cannot explain are absorbed into ``θ̂``, which then drifts
without bound (an hour at ``a_h = 0`` took the 2-link ``θ̂₂`` to the wrong sign). The law
therefore projects every update onto a closed convex set ``Ω`` of plausible parameters:

``Ω = B ∩ K``
    ``B`` a box ``low ≤ θ ≤ high`` derived from the nominal arm with documented margins
    (:meth:`controller.arm.planar2.TwoLinkParams.plausible_set`); ``K`` (2-link layout
    only) the inertia cone ``θ₁(θ₀ − θ₁) − θ₂² ≥ ε``. For the 2-link arm
    ``det M̂(q) = θ₀θ₁ − θ₁² − θ₂² cos² q₂ ≥ θ₁(θ₀ − θ₁) − θ₂²``, so on ``K`` (with ``θ₁ > 0``
    from ``B``) the estimated inertia matrix is positive definite at every ``q``. What the
    law keeps is ``f ≥ ε/2`` (``det M̂ ≥ ε/2``): the clip is accepted down to ``ε/2``, and
    below it the update is projected onto ``f ≥ ε``, a hysteresis that keeps an estimate
    riding the cone from running the active-set search on every tick.

Projection in the metric of the Lyapunov function, ``‖v‖²_{L⁻¹} = Σ vᵢ²/Lᵢ``, exact: onto
``B`` it is a clip per coordinate (``L`` is diagonal); onto ``K`` it follows from the
Lagrange condition ``(L⁻¹ − μA)θ = L⁻¹u`` with ``f(θ) = ½θᵀAθ`` and a bisection on ``μ``
(``f(θ(μ))`` increases strictly with ``μ``); onto ``B ∩ K`` by the active set: the clip if
it lies in ``K``, else the closest feasible candidate among "these of ``θ₀, θ₁, θ₂`` at these
bounds, the others projected onto the cone" (the true projection is one of them). The
projection onto a convex set that contains the true ``θ`` brings the point no farther from
it in that metric, so ``½‖θ − θ̂⁺‖²_{L⁻¹} ≤ ½‖θ − u‖²_{L⁻¹}`` for the unprojected ``u``:
projection never increases the Lyapunov function (the argument is in
``docs/control-law.md``). Should no candidate be feasible (impossible while ``B ∩ K`` is not
empty; tested), the step keeps the previous ``θ̂``, which is in ``Ω``.

An optional dead-zone suspends adaptation while ``‖K_s s‖`` (N·m, the damping torque the
sliding error commands) is within what unmodelled friction and sensor noise alone produce:
there the update would only integrate the disturbance into ``θ̂``.

Pure numpy and math; the compiled 2-DOF path (:mod:`controller.law.fast2dof`) implements
the same steps and the tests hold the two together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.law.checks import finite_array
from controller.law.params import ParameterError

Vec = NDArray[np.float64]

#: How far (in the units of each entry) a cone-projected entry may overshoot its bound and
#: still count as inside the box (it is then clipped).
BOX_SLACK = 1e-12
#: Bisection steps of the exact projection onto the cone (relative width 2⁻¹⁰⁰: enough
#: also when a fixed entry's huge weight stretches the bracket).
BISECTIONS = 100
#: A diagonal gain below this is treated as this in the projection metric (a frozen
#: parameter is, in effect, not moved by the projection).
MIN_GAIN = 1e-12


@dataclass(frozen=True)
class ParameterSet:
    """The convex set ``Ω`` of plausible ``θ̂`` and the dead-zone of the adaptation.

    Parameters
    ----------
    low, high : tuple of float
        The box ``B`` (units of each ``θ`` entry); ``-inf`` / ``inf`` leave a side open.
    inertia_margin : float or None
        ``ε`` of the cone ``θ₁(θ₀ − θ₁) − θ₂² ≥ ε`` (kg²·m⁴, 2-link layout); ``None`` for no
        cone (an arm with another parameter layout, or no projection).
    deadzone : float
        ``‖K_s s‖`` (N·m) at or below which ``θ̂`` is not adapted; 0 turns it off.
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    inertia_margin: float | None = None
    deadzone: float = 0.0
    _bounds: tuple[Vec, Vec] = field(init=False, repr=False, compare=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        low = tuple(float(v) for v in self.low)
        high = tuple(float(v) for v in self.high)
        if len(low) != len(high) or not low:
            raise ParameterError.nonfinite(
                "high", self.high, f"must have as many entries as low ({len(low)})"
            )
        for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
            if math.isnan(lo) or math.isnan(hi) or not lo <= hi:
                raise ParameterError.nonfinite(
                    f"low[{i}], high[{i}]", (lo, hi), "must be numbers with low <= high"
                )
        if self.inertia_margin is not None:
            eps = float(self.inertia_margin)
            if not (math.isfinite(eps) and eps > 0.0) or len(low) < 3 or low[1] <= 0.0:
                raise ParameterError.nonfinite(
                    "inertia_margin",
                    self.inertia_margin,
                    "must be finite and positive, with at least 3 parameters and low[1] > 0",
                )
            object.__setattr__(self, "inertia_margin", eps)
        if not (math.isfinite(self.deadzone) and self.deadzone >= 0.0):
            raise ParameterError.nonfinite("deadzone", self.deadzone, "must be finite and >= 0")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "_bounds", (np.array(low), np.array(high)))
        object.__setattr__(self, "deadzone", float(self.deadzone))

    @classmethod
    def unbounded(cls, p: int) -> ParameterSet:
        """No projection and no dead-zone: the paper's plain update (for comparison)."""
        return cls((-math.inf,) * p, (math.inf,) * p)

    @property
    def bounded(self) -> bool:
        """Whether any side of the box is closed or the cone is on."""
        return self.inertia_margin is not None or any(
            math.isfinite(v) for v in self.low + self.high
        )

    def contains(self, theta: ArrayLike, *, slack: float = 1e-12) -> bool:
        """``theta`` is in ``B`` and, with the cone, ``f(θ) ≥ ε/2`` (what the law keeps)."""
        t = np.asarray(theta, dtype=float)
        lo, hi = np.asarray(self.low), np.asarray(self.high)
        if not (np.all(t >= lo - slack) and np.all(t <= hi + slack)):
            return False
        if self.inertia_margin is None:
            return True
        return inertia_function(t) >= 0.5 * self.inertia_margin - slack

    def project(self, theta_prev: ArrayLike, update: ArrayLike, gains: ArrayLike) -> Vec:
        """``θ̂⁺ ∈ Ω`` from the unprojected ``update`` (``θ̂ − dt L Yᵀ s``), in the metric
        ``L⁻¹`` of the diagonal ``gains``; ``theta_prev`` is kept if the alternation fails."""
        return self.project_unchecked(
            finite_array("theta_prev", theta_prev),
            finite_array("update", update),
            finite_array("gains", gains),
        )

    def project_unchecked(self, prev: Vec, u: Vec, gains: Vec) -> Vec:
        """:meth:`project` for float arrays already checked finite (the control step's)."""
        gam = np.maximum(gains, MIN_GAIN)
        lo, hi = self._bounds
        v = np.clip(u, lo, hi)
        eps = self.inertia_margin
        if eps is None or inertia_function(v) >= 0.5 * eps:
            return v
        best: tuple[float, float, float] | None = None
        best_d = math.inf
        for code in range(27):
            cand = _candidate(code, u, lo, hi, gam, eps)
            if cand is None:
                continue
            d = sum((cand[i] - float(u[i])) ** 2 / float(gam[i]) for i in range(3))
            if d < best_d:
                best, best_d = cand, d
        if best is None:
            return prev.copy()
        v[0], v[1], v[2] = best
        return v


def _candidate(
    code: int, u: Vec, lo: Vec, hi: Vec, gam: Vec, eps: float
) -> tuple[float, float, float] | None:
    """Active-set candidate ``code`` (base 3 per entry: free, at ``low``, at ``high``): the
    fixed entries at their bounds, the free ones projected onto the cone; ``None`` if a free
    entry leaves the box or the point misses ``f ≥ ε/2``."""
    mode = (code % 3, (code // 3) % 3, code // 9)
    start = [
        float(u[i]) if mode[i] == 0 else float(lo[i] if mode[i] == 1 else hi[i]) for i in range(3)
    ]
    g = [float(gam[i]) if mode[i] == 0 else MIN_GAIN for i in range(3)]
    x = list(project_cone(start[0], start[1], start[2], np.array(g), eps))
    if not all(math.isfinite(v) for v in x):
        return None
    for i in range(3):
        if mode[i] != 0:
            x[i] = start[i]
        elif not (lo[i] - BOX_SLACK <= x[i] <= hi[i] + BOX_SLACK):
            return None
        x[i] = min(float(hi[i]), max(float(lo[i]), x[i]))
    if inertia_function(np.array(x)) < 0.5 * eps:
        return None
    return x[0], x[1], x[2]


def inertia_function(theta: ArrayLike) -> float:
    """``f(θ) = θ₁(θ₀ − θ₁) − θ₂²`` (kg²·m⁴), a lower bound of ``det M̂(q)`` for the 2-link
    layout; the cone is ``f ≥ ε``."""
    t = np.asarray(theta, dtype=float)
    return float(t[1] * (t[0] - t[1]) - t[2] * t[2])


def _solve(u0: float, u1: float, u2: float, d: tuple[float, float, float], mu: float) -> Vec:
    d0, d1, d2 = d
    det = d0 * (d1 + 2.0 * mu) - mu * mu
    if not det > 0.0:  # at or beyond μ_max (rounding): outside the domain of θ(μ)
        return np.full(3, math.nan)
    b0, b1 = d0 * u0, d1 * u1
    return np.array(
        [
            ((d1 + 2.0 * mu) * b0 + mu * b1) / det,
            (mu * b0 + d0 * b1) / det,
            d2 * u2 / (d2 + 2.0 * mu),
        ]
    )


def project_cone(
    u0: float, u1: float, u2: float, gains: ArrayLike, eps: float
) -> tuple[float, float, float]:
    """Exact projection of ``(u0, u1, u2)`` onto ``f ≥ eps`` in the metric ``L⁻¹``.

    With ``A`` the Hessian of ``f`` (``[[0, 1, 0], [1, −2, 0], [0, 0, −2]]``) the closest point
    is ``θ(μ) = (D − μA)⁻¹ D u``, ``D = L⁻¹``, for the ``μ ∈ [0, μ_max)`` where ``f(θ(μ)) = eps``;
    ``f(θ(μ))`` increases strictly there (its derivative is ``(Aθ)ᵀ(D − μA)⁻¹(Aθ) > 0``) and
    ``μ_max = d₀ + sqrt(d₀² + d₀d₁)`` is where ``D − μA`` stops being positive definite.
    """
    g = np.asarray(gains, dtype=float)
    d0, d1, d2 = (1.0 / max(float(g[i]), MIN_GAIN) for i in range(3))
    d = (d0, d1, d2)
    if inertia_function(np.array([u0, u1, u2])) >= eps:
        return u0, u1, u2
    mu_max = d[0] + math.sqrt(d[0] * d[0] + d[0] * d[1])
    lo, hi = 0.0, mu_max
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if inertia_function(_solve(u0, u1, u2, d, mid)) < eps:  # NaN beyond μ_max: False
            lo = mid
        else:
            hi = mid
    x = _solve(u0, u1, u2, d, hi)
    if not np.isfinite(x).all():
        x = _solve(u0, u1, u2, d, lo)
    return float(x[0]), float(x[1]), float(x[2])
