"""Validated parameters of the region-based law (SI units throughout).

Every value that reaches the law passes through :class:`LawParams`; a wrong value raises
:class:`ParameterError` naming the parameter, its value and the allowed range. The
controller builds its parameters here even when the server has validated them already.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Literal

from controller.law.constants import derive
from controller.law.errors import ParameterError as ParameterError  # re-exported

ARReading = Literal["paper", "exact"]
Target = Literal["clock", "paper"]


@dataclass(frozen=True)
class Bound:
    """Closed interval ``[low, high]`` and unit of one parameter."""

    low: float
    high: float
    unit: str


#: Allowed ranges. Wider than the paper's examples so engineers can explore, narrow enough
#: that the law stays well-defined (``p < 4/27`` keeps ``k_p/k1 = p`` solvable).
BOUNDS: dict[str, Bound] = {
    "a_h": Bound(0.0, 0.3, "m"),
    "a": Bound(1.0, 10000.0, "1/m²"),
    "k1": Bound(10.0, 30000.0, "N/m"),
    "p": Bound(1e-5, 0.1, ""),
    "h_t": Bound(0.002, 0.1, "m"),
    "alpha": Bound(0.0, 0.1, "m/(N·s)"),
    "K_s": Bound(0.01, 500.0, "N·m·s/rad"),
    "L": Bound(0.0, 100.0, ""),
    "beta": Bound(0.0, math.radians(80.0), "rad"),
    "w_s": Bound(1e-4, 0.1, "m/s"),
    "force_limit": Bound(1.0, 300.0, "N"),
    "torque_limit": Bound(0.1, 500.0, "N·m"),
    "speed_limit": Bound(0.05, 5.0, "m/s"),
    "guard_margin": Bound(1e-3, 0.9, ""),
}


def _check(name: str, value: object) -> float:
    bound = BOUNDS[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        unit = f" {bound.unit}" if bound.unit else ""
        raise ParameterError(
            name,
            value,
            bound.low,
            bound.high,
            bound.unit,
            f"{name} = {value!r} must be a number in [{bound.low:g}, {bound.high:g}]{unit}",
        )
    number = float(value)
    if not (math.isfinite(number) and bound.low <= number <= bound.high):
        raise ParameterError(name, value, bound.low, bound.high, bound.unit)
    return number


def _check_vector(name: str, value: object) -> tuple[float, ...]:
    items: Sequence[Any] = value if isinstance(value, Sequence) else (value,)
    if isinstance(value, str) or len(items) == 0:
        bound = BOUNDS[name]
        raise ParameterError(name, value, bound.low, bound.high, bound.unit)
    return tuple(_check(name, item) for item in items)


@dataclass(frozen=True)
class LawParams:
    """Parameters of the region-based controller, validated on construction.

    Parameters
    ----------
    a_h : float
        Radius of the human-dominant region H-DR, m.
    a : float
        Steepness of the stiffness profile, 1/m² (the paper's ``3e-2`` read as 30).
    k1 : float
        Stiffness scale, N/m; the peak of ``k_p`` is ``4 k1 / 27``.
    p : float
        Relative threshold that ends R-DR: ``k_p(a_r) / k1 = p``.
    h_t : float
        Width of the transitional safety-stop subregion TS-SR, m.
    alpha : float
        Weight of the stiffness term in the sliding vector, m/(N·s).
    K_s : tuple of float
        Diagonal sliding (damping) gain per joint, N·m·s/rad; a scalar is broadcast.
    L : tuple of float
        Diagonal adaptation gain per dynamic parameter; a scalar is broadcast, 0 freezes θ̂.
    beta : float
        Half-angle of the retaining sector RR, rad, in [0, 80°].
    w_s : float
        Sliding-vector norm below which the interaction force fades (μ_s), m/s.
    force_limit : float
        Saturation of every task-space force the controller commands (restoring force and
        the interaction compensation), N. Applied at run time; parameters whose peak
        restoring force exceeds it are accepted and saturated.
    torque_limit : tuple of float
        Per-joint saturation of the commanded torque, N·m; a scalar is broadcast.
    speed_limit : float
        Hand speed above which the safety monitor stops the rig, m/s.
    a_r_reading : {"paper", "exact"}
        ``paper`` solves ``k_p / k1 = p`` with ``(1 − v)² ≈ 1`` as the paper did; ``exact``
        takes the exact root of ``v (1 − v)² = p``.
    target : {"clock", "paper"}
        How the desired point is weighted outside R-DR (errata §5). ``clock`` (the product):
        the target stays on the path and the exercise clock runs at rate ``w``, so the
        target slows down across TS-SR and stops in SS-SR; ``A = 0`` and ``ℳ = I``.
        ``paper``: the printed ``x_d = w x_des`` sliding to the robot base, with ``A``, ``ℳ``
        and the singularity guard; kept for comparison, general path only.
    guard_margin : float
        Smallest ``det(I − A)`` the law lets ``ℳ`` reach before the singularity guard
        rescales ``A`` (``target = "paper"``).
    """

    a_h: float = 0.0
    a: float = 30.0
    k1: float = 2000.0
    p: float = 1e-3
    h_t: float = 0.01
    alpha: float = 5e-3
    K_s: tuple[float, ...] = (10.0, 6.0)
    L: tuple[float, ...] = (0.5,)
    beta: float = math.pi / 6.0
    w_s: float = 0.01
    force_limit: float = 80.0
    torque_limit: tuple[float, ...] = (60.0,)
    speed_limit: float = 2.0
    a_r_reading: ARReading = "paper"
    target: Target = "clock"
    guard_margin: float = 0.1
    _derived: Any = field(init=False, repr=False, compare=False, hash=False, default=None)

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name in ("a_r_reading", "target", "_derived"):
                continue
            value = getattr(self, f.name)
            checked: object
            if f.name in ("K_s", "L", "torque_limit"):
                checked = _check_vector(f.name, value)
            else:
                checked = _check(f.name, value)
            object.__setattr__(self, f.name, checked)
        if self.a_r_reading not in ("paper", "exact"):
            raise ParameterError.choice("a_r_reading", self.a_r_reading, ("paper", "exact"))
        if self.target not in ("clock", "paper"):
            raise ParameterError.choice("target", self.target, ("clock", "paper"))
        object.__setattr__(self, "_derived", derive(self))

    def gains_for(self, n: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``K_s`` and ``torque_limit`` broadcast to ``n`` joints."""
        return _broadcast("K_s", self.K_s, n), _broadcast("torque_limit", self.torque_limit, n)

    def adaptation_for(self, p: int) -> tuple[float, ...]:
        """``L`` broadcast to ``p`` dynamic parameters."""
        return _broadcast("L", self.L, p)

    def replace(self, **changes: Any) -> LawParams:
        """A copy with some fields changed, validated again."""
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        values.update(changes)
        return LawParams(**values)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values of every field."""
        return {
            f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
            for f in fields(self)
            if f.init
        }


def _broadcast(name: str, values: tuple[float, ...], n: int) -> tuple[float, ...]:
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} entries; expected 1 or {n}")
    return values
