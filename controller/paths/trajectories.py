"""Desired hand paths in the horizontal plane of a planar rehabilitation robot.

Every trajectory is a closed geometric path ``p(φ)`` with analytic derivatives
``p'(φ)`` and ``p''(φ)``, traversed with a phase ``φ(t)`` whose rate ramps up smoothly
from rest. Positions are in metres (robot base frame), times in seconds.

Phase law
---------
With ``ω = 2π / period`` and the C² quintic smoothstep ``S(u) = 6u⁵ − 15u⁴ + 10u³``::

    t < ramp:  φ = ω·ramp·(u⁶ − 3u⁵ + 5u⁴/2),  φ̇ = ω S(u),  φ̈ = ω S'(u) / ramp,  u = t/ramp
    t ≥ ramp:  φ = ω (t − ramp/2),             φ̇ = ω,       φ̈ = 0

so the hand starts at rest (``ẋ = ẍ = 0`` at ``t = 0``) and the motion is C² at
``t = ramp``. The Cartesian sample is ``x = p(φ)``, ``ẋ = p'(φ) φ̇`` and
``ẍ = p''(φ) φ̇² + p'(φ) φ̈``.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "TRAJECTORIES",
    "Circle",
    "Ellipse",
    "FigureEight",
    "Harmonics",
    "Line",
    "Sample6",
    "Trajectory",
    "TrajectoryError",
    "TrajectorySample",
    "build_trajectory",
    "make_trajectory",
    "ramped_phase",
    "validate",
]

FloatArray = NDArray[np.float64]
#: One sample as plain floats: ``(x, y, ẋ, ẏ, ẍ, ÿ)`` in m, m/s, m/s² (or, for a path at one
#: phase, ``p``, ``p'``, ``p''`` in m, m/rad, m/rad²).
Sample6 = tuple[float, float, float, float, float, float]
#: A path as ``c + A₁ (cos φ, sin φ) + A₂ (cos 2φ, sin 2φ)`` (:meth:`Trajectory.harmonics`):
#: ``(c, A₁, A₂)``, m, the matrices row-major.
Harmonics = tuple[
    tuple[float, float], tuple[float, float, float, float], tuple[float, float, float, float]
]

_MAX_SPEED_SAMPLES = 4096  # multiple of 4: phases 0, π/2, π, 3π/2 are sampled exactly
_VALIDATE_SAMPLES = 4000  # samples per period used by `validate`


#: Why a path is refused, for a machine (the message says it in words): it leaves the
#: workspace, it comes too close to a singularity of the arm, or it is otherwise invalid.
PATH_OUTSIDE_REACH = "path-outside-reach"
PATH_NEAR_SINGULARITY = "path-near-singularity"
PATH_INVALID = "path-invalid"


class TrajectoryError(ValueError):
    """Invalid trajectory parameter, sample time or infeasible path: ``code`` names the
    cause (``PATH_*``), ``values`` its numbers (SI: m, s) or words."""

    def __init__(
        self,
        message: str,
        code: str = PATH_INVALID,
        values: dict[str, float | str] | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.values: dict[str, float | str] = dict(values or {})


@dataclass(frozen=True)
class TrajectorySample:
    """Desired hand state at ``N`` instants.

    Attributes
    ----------
    x : NDArray[np.float64], shape (N, 2)
        Position (m).
    xd : NDArray[np.float64], shape (N, 2)
        Velocity (m/s).
    xdd : NDArray[np.float64], shape (N, 2)
        Acceleration (m/s²).
    """

    x: FloatArray
    xd: FloatArray
    xdd: FloatArray

    def __post_init__(self) -> None:
        shape = np.shape(self.x)
        for label in ("x", "xd", "xdd"):
            arr = np.ascontiguousarray(getattr(self, label), dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape != shape:
                raise TrajectoryError(
                    f"TrajectorySample.{label} has shape {arr.shape}; expected (N, 2) "
                    f"with the same N for x, xd and xdd (x has shape {shape})"
                )
            object.__setattr__(self, label, arr)

    def __len__(self) -> int:
        return int(self.x.shape[0])


# --------------------------------------------------------------------------- validation


def _bad(owner: str, param: str, value: object, allowed: str) -> TrajectoryError:
    return TrajectoryError(f"{owner}.{param} = {value!r} is invalid; allowed: {allowed}")


def _real(owner: str, param: str, value: object, allowed: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _bad(owner, param, value, allowed)
    out = float(value)
    if not math.isfinite(out):
        raise _bad(owner, param, value, allowed)
    return out


def _positive(owner: str, param: str, value: object) -> float:
    out = _real(owner, param, value, "a finite real number in (0, inf)")
    if out <= 0.0:
        raise _bad(owner, param, value, "a finite real number in (0, inf)")
    return out


def _non_negative(owner: str, param: str, value: object) -> float:
    out = _real(owner, param, value, "a finite real number in [0, inf)")
    if out < 0.0:
        raise _bad(owner, param, value, "a finite real number in [0, inf)")
    return out


def _pair(owner: str, param: str, value: object, allowed: str) -> tuple[float, float]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise _bad(owner, param, value, allowed)
    try:
        items: tuple[object, ...] = tuple(value)
    except TypeError:  # e.g. a 0-d array
        raise _bad(owner, param, value, allowed) from None
    if len(items) != 2:
        raise _bad(owner, param, value, allowed)
    return (_real(owner, param, items[0], allowed), _real(owner, param, items[1], allowed))


def _point(owner: str, param: str, value: object) -> tuple[float, float]:
    return _pair(owner, param, value, "a pair (x, y) of finite real numbers, m")


def _as_times(t: ArrayLike) -> FloatArray:
    arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if arr.ndim != 1:
        raise TrajectoryError(f"t must be a 1-D array of times; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise TrajectoryError("t must contain only finite times")
    if arr.size and float(arr.min()) < 0.0:
        raise TrajectoryError(f"t must be >= 0 s; got min(t) = {float(arr.min())!r}")
    return arr


# --------------------------------------------------------------------------- base class


@numba.njit(cache=True)
def ramped_phase(omega: float, ramp: float, t: float) -> tuple[float, float, float]:
    """The phase law of the module docstring at one time ``t >= 0`` (s), for the phase rate
    ``omega`` (rad/s) and the ramp ``ramp`` (s): ``φ, φ̇, φ̈`` (rad, rad/s, rad/s²). Compiled,
    so the loop's compiled plan and :meth:`Trajectory.phase_at` share it."""
    if ramp == 0.0:
        return omega * t, omega, 0.0
    u = min(1.0, t / ramp)
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) ** 2
    if t < ramp:
        phi = omega * ramp * (u2 * u2 * (2.5 + u * (-3.0 + u)))
    else:
        phi = omega * (t - 0.5 * ramp)
    return phi, omega * s, omega * ds / ramp


class Trajectory(ABC):
    """Closed planar path ``p(φ)`` traversed with a smoothly ramped phase ``φ(t)``.

    Concrete subclasses are frozen dataclasses that define the fields ``period`` (s, time
    per lap after the ramp) and ``ramp`` (s, duration of the phase-rate ramp; 0 = none),
    a class-level ``name`` and :meth:`path`.
    """

    name: ClassVar[str]
    period: float
    ramp: float

    def _check_timing(self) -> None:
        owner = type(self).__name__
        object.__setattr__(self, "period", _positive(owner, "period", self.period))
        object.__setattr__(self, "ramp", _non_negative(owner, "ramp", self.ramp))

    @property
    def omega(self) -> float:
        """Phase rate after the ramp, ``2π / period`` (rad/s)."""
        return 2.0 * math.pi / self.period

    @abstractmethod
    def path(self, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Geometric path and its phase derivatives.

        Parameters
        ----------
        phi : NDArray[np.float64], shape (N,)
            Phase (rad); the path has period 2π in ``phi``.

        Returns
        -------
        p, dp, ddp : NDArray[np.float64], shape (N, 2)
            ``p(φ)`` (m), ``p'(φ)`` (m/rad) and ``p''(φ)`` (m/rad²).
        """

    def phase(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Phase and its time derivatives.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times ``t >= 0`` (s).

        Returns
        -------
        phi, phid, phidd : NDArray[np.float64], shape (N,)
            ``φ`` (rad), ``φ̇`` (rad/s) and ``φ̈`` (rad/s²).
        """
        t = _as_times(t)
        omega = self.omega
        if self.ramp == 0.0:
            return omega * t, np.full_like(t, omega), np.zeros_like(t)
        u = np.clip(t / self.ramp, 0.0, 1.0)
        u2 = u * u
        s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
        ds = 30.0 * u2 * (1.0 - u) ** 2
        integral = u2 * u2 * (2.5 + u * (-3.0 + u))
        phi = np.where(t < self.ramp, omega * self.ramp * integral, omega * (t - 0.5 * self.ramp))
        return phi, omega * s, omega * ds / self.ramp

    def sample(self, t: ArrayLike) -> TrajectorySample:
        """Desired position, velocity and acceleration at the times ``t``.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times ``t >= 0`` (s); a scalar is treated as one sample.

        Returns
        -------
        TrajectorySample
            Arrays of shape (N, 2) in m, m/s and m/s².
        """
        phi, phid, phidd = self.phase(t)
        p, dp, ddp = self.path(phi)
        xd = dp * phid[:, None]
        xdd = ddp * (phid * phid)[:, None] + dp * phidd[:, None]
        return TrajectorySample(x=p, xd=xd, xdd=xdd)

    def phase_at(self, t: float) -> tuple[float, float, float]:
        """Scalar :meth:`phase` for one time ``t >= 0`` (s): ``φ, φ̇, φ̈`` (rad, rad/s, rad/s²),
        the same formulas in plain floats (the control loop's path, no numpy)."""
        if not (0.0 <= t < math.inf):
            raise TrajectoryError(f"t must be a finite time >= 0 s; got {t!r}")
        return ramped_phase(self.omega, self.ramp, t)

    def path_at(self, phi: float) -> Sample6:
        """Scalar :meth:`path` at one phase (rad): ``p, p', p''`` flattened (m, m/rad,
        m/rad²). Subclasses override it with plain-float formulas; this fallback evaluates
        the vectorised path."""
        p, dp, ddp = self.path(np.array([phi]))
        return (
            float(p[0, 0]),
            float(p[0, 1]),
            float(dp[0, 0]),
            float(dp[0, 1]),
            float(ddp[0, 0]),
            float(ddp[0, 1]),
        )

    def sample_at(self, t: float) -> Sample6:
        """Scalar :meth:`sample` for one time ``t >= 0`` (s): ``(x, y, ẋ, ẏ, ẍ, ÿ)`` in m,
        m/s, m/s² as plain floats. Equal to ``sample([t])`` up to rounding; a few µs where
        the vectorised call on one sample takes tens."""
        phi, phid, phidd = self.phase_at(t)
        px, py, dpx, dpy, ddpx, ddpy = self.path_at(phi)
        phid2 = phid * phid
        return (
            px,
            py,
            dpx * phid,
            dpy * phid,
            ddpx * phid2 + dpx * phidd,
            ddpy * phid2 + dpy * phidd,
        )

    def harmonics(self) -> Harmonics | None:
        """The path as ``p(φ) = c + A₁ (cos φ, sin φ) + A₂ (cos 2φ, sin 2φ)``: ``c`` (m) and the
        2×2 matrices ``A₁``, ``A₂`` (m) row-major, or ``None`` for a path of another form. All
        built-in paths are such sums, so one compiled sampler evaluates any of them."""
        return None

    def max_speed(self) -> float:
        """Peak hand speed after the ramp (m/s).

        Computed as ``ω · max‖p'(φ)‖`` over 4096 equally spaced phases (exact for the
        built-in paths, whose speed maxima lie at multiples of π/2).
        """
        phi = np.linspace(0.0, 2.0 * math.pi, _MAX_SPEED_SAMPLES, endpoint=False)
        _, dp, _ = self.path(phi)
        return self.omega * float(np.max(np.hypot(dp[:, 0], dp[:, 1])))


# --------------------------------------------------------------------------- paths


@dataclass(frozen=True)
class Circle(Trajectory):
    """Circle ``p(φ) = c + r (cos φ, ±sin φ)``, starting at ``c + (r, 0)``.

    Parameters
    ----------
    center : tuple of float
        Centre ``c`` (m).
    radius : float
        Radius ``r > 0`` (m).
    period : float
        Time per lap after the ramp (s).
    clockwise : bool
        Direction of travel seen from above (+z up); False = counter-clockwise.
    ramp : float
        Duration of the phase-rate ramp (s); 0 = no ramp.
    """

    name: ClassVar[str] = "circle"

    center: tuple[float, float] = (0.0, 0.45)
    radius: float = 0.10
    period: float = 8.0
    clockwise: bool = False
    ramp: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("Circle", "center", self.center))
        object.__setattr__(self, "radius", _positive("Circle", "radius", self.radius))
        if not isinstance(self.clockwise, bool | np.bool_):
            raise _bad("Circle", "clockwise", self.clockwise, "True or False")
        object.__setattr__(self, "clockwise", bool(self.clockwise))
        self._check_timing()

    def path(self, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """See :meth:`Trajectory.path`."""
        sign = -1.0 if self.clockwise else 1.0
        r = self.radius
        c, s = np.cos(phi), np.sin(phi)
        p = np.stack([self.center[0] + r * c, self.center[1] + sign * r * s], axis=-1)
        dp = np.stack([-r * s, sign * r * c], axis=-1)
        ddp = np.stack([-r * c, -sign * r * s], axis=-1)
        return p, dp, ddp

    def path_at(self, phi: float) -> Sample6:
        """See :meth:`Trajectory.path_at`."""
        sign = -1.0 if self.clockwise else 1.0
        r = self.radius
        c, s = math.cos(phi), math.sin(phi)
        return (
            self.center[0] + r * c,
            self.center[1] + sign * r * s,
            -r * s,
            sign * r * c,
            -r * c,
            -sign * r * s,
        )

    def harmonics(self) -> Harmonics:
        """See :meth:`Trajectory.harmonics`."""
        r = self.radius
        sign = -1.0 if self.clockwise else 1.0
        return self.center, (r, 0.0, 0.0, sign * r), (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Ellipse(Trajectory):
    """Ellipse ``p(φ) = c + R(angle) (a cos φ, b sin φ)``, counter-clockwise.

    Parameters
    ----------
    center : tuple of float
        Centre ``c`` (m).
    semi_axes : tuple of float
        Semi-axes ``(a, b)``, both > 0 (m); ``a`` lies along the rotated x axis.
    angle : float
        Rotation of the ``a`` axis from the world x axis (rad, counter-clockwise).
    period : float
        Time per lap after the ramp (s).
    ramp : float
        Duration of the phase-rate ramp (s); 0 = no ramp.
    """

    name: ClassVar[str] = "ellipse"

    center: tuple[float, float] = (0.0, 0.45)
    semi_axes: tuple[float, float] = (0.12, 0.07)
    angle: float = 0.0
    period: float = 8.0
    ramp: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("Ellipse", "center", self.center))
        allowed = "a pair (a, b) of finite real numbers in (0, inf), m"
        axes = _pair("Ellipse", "semi_axes", self.semi_axes, allowed)
        if min(axes) <= 0.0:
            raise _bad("Ellipse", "semi_axes", self.semi_axes, allowed)
        object.__setattr__(self, "semi_axes", axes)
        angle = _real("Ellipse", "angle", self.angle, "a finite real number, rad")
        object.__setattr__(self, "angle", angle)
        self._check_timing()

    def path(self, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """See :meth:`Trajectory.path`."""
        a, b = self.semi_axes
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        rot = np.array([[ca, -sa], [sa, ca]])
        c, s = np.cos(phi), np.sin(phi)
        q = np.stack([a * c, b * s], axis=-1)
        dq = np.stack([-a * s, b * c], axis=-1)
        p = q @ rot.T + np.asarray(self.center)
        return p, dq @ rot.T, -q @ rot.T

    def path_at(self, phi: float) -> Sample6:
        """See :meth:`Trajectory.path_at`."""
        a, b = self.semi_axes
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        qx, qy = a * math.cos(phi), b * math.sin(phi)
        dqx, dqy = -a * math.sin(phi), b * math.cos(phi)
        return (
            ca * qx - sa * qy + self.center[0],
            sa * qx + ca * qy + self.center[1],
            ca * dqx - sa * dqy,
            sa * dqx + ca * dqy,
            -(ca * qx - sa * qy),
            -(sa * qx + ca * qy),
        )

    def harmonics(self) -> Harmonics:
        """See :meth:`Trajectory.harmonics`."""
        a, b = self.semi_axes
        ca, sa = math.cos(self.angle), math.sin(self.angle)
        return self.center, (ca * a, -sa * b, sa * a, ca * b), (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Line(Trajectory):
    """Reach and return ``p(φ) = start + (end − start)(1 − cos φ)/2``.

    The hand is at ``start`` at ``φ = 0 (mod 2π)`` and at ``end`` at ``φ = π``, with zero
    speed at both ends: one reach out and back per period.

    Parameters
    ----------
    start, end : tuple of float
        End points (m); they must differ.
    period : float
        Time for one reach out and back after the ramp (s).
    ramp : float
        Duration of the phase-rate ramp (s); 0 = no ramp.
    """

    name: ClassVar[str] = "line"

    start: tuple[float, float] = (-0.12, 0.45)
    end: tuple[float, float] = (0.12, 0.45)
    period: float = 6.0
    ramp: float = 1.0

    def __post_init__(self) -> None:
        start = _point("Line", "start", self.start)
        end = _point("Line", "end", self.end)
        if start == end:
            raise _bad("Line", "end", self.end, f"a point (x, y) in m different from start={start}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        self._check_timing()

    def path(self, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """See :meth:`Trajectory.path`."""
        start = np.asarray(self.start)
        half = 0.5 * (np.asarray(self.end) - start)
        c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
        return start + half * (1.0 - c), half * s, half * c

    def path_at(self, phi: float) -> Sample6:
        """See :meth:`Trajectory.path_at`."""
        hx, hy = 0.5 * (self.end[0] - self.start[0]), 0.5 * (self.end[1] - self.start[1])
        c, s = math.cos(phi), math.sin(phi)
        return (
            self.start[0] + hx * (1.0 - c),
            self.start[1] + hy * (1.0 - c),
            hx * s,
            hy * s,
            hx * c,
            hy * c,
        )

    def harmonics(self) -> Harmonics:
        """See :meth:`Trajectory.harmonics`."""
        hx, hy = 0.5 * (self.end[0] - self.start[0]), 0.5 * (self.end[1] - self.start[1])
        middle = (self.start[0] + hx, self.start[1] + hy)
        return middle, (-hx, 0.0, -hy, 0.0), (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FigureEight(Trajectory):
    """Figure eight: lemniscate of Gerono with horizontal lobes.

    ``p(φ) = c + (w/2 · sin φ, h/2 · sin 2φ)``, which satisfies the Gerono equation
    ``X⁴ = X² − Y²`` with ``X = 2(x − cx)/w`` and ``Y = (y − cy)/h``. It starts at the
    crossing point ``c`` heading up and to the right (+x, +y), runs the right lobe
    counter-clockwise and the left lobe clockwise, and spans ``w × h``.

    Parameters
    ----------
    center : tuple of float
        Crossing point ``c`` (m).
    width, height : float
        Total extent along x and y, both > 0 (m).
    period : float
        Time for both lobes after the ramp (s).
    ramp : float
        Duration of the phase-rate ramp (s); 0 = no ramp.
    """

    name: ClassVar[str] = "figure8"

    center: tuple[float, float] = (0.0, 0.45)
    width: float = 0.24
    height: float = 0.12
    period: float = 10.0
    ramp: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("FigureEight", "center", self.center))
        object.__setattr__(self, "width", _positive("FigureEight", "width", self.width))
        object.__setattr__(self, "height", _positive("FigureEight", "height", self.height))
        self._check_timing()

    def path(self, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """See :meth:`Trajectory.path`."""
        hw, hh = 0.5 * self.width, 0.5 * self.height
        s1, c1 = np.sin(phi), np.cos(phi)
        s2, c2 = np.sin(2.0 * phi), np.cos(2.0 * phi)
        p = np.stack([self.center[0] + hw * s1, self.center[1] + hh * s2], axis=-1)
        dp = np.stack([hw * c1, 2.0 * hh * c2], axis=-1)
        ddp = np.stack([-hw * s1, -4.0 * hh * s2], axis=-1)
        return p, dp, ddp

    def path_at(self, phi: float) -> Sample6:
        """See :meth:`Trajectory.path_at`."""
        hw, hh = 0.5 * self.width, 0.5 * self.height
        s1, c1 = math.sin(phi), math.cos(phi)
        s2, c2 = math.sin(2.0 * phi), math.cos(2.0 * phi)
        return (
            self.center[0] + hw * s1,
            self.center[1] + hh * s2,
            hw * c1,
            2.0 * hh * c2,
            -hw * s1,
            -4.0 * hh * s2,
        )

    def harmonics(self) -> Harmonics:
        """See :meth:`Trajectory.harmonics`."""
        return self.center, (0.0, 0.5 * self.width, 0.0, 0.0), (0.0, 0.0, 0.0, 0.5 * self.height)


# --------------------------------------------------------------------------- feasibility


def _validation_samples(traj: Trajectory) -> tuple[NDArray[np.float64], ...]:
    """Times (s), points (m) and phases (rad) :func:`validate` and :func:`validate_box`
    check: 4000 per period over the ramp (at most 40000) and one full period after it."""
    # the ramp retraces part of the same path, so its sample count may safely be capped
    n_ramp = min(math.ceil(_VALIDATE_SAMPLES * traj.ramp / traj.period), 10 * _VALIDATE_SAMPLES)
    t = np.linspace(0.0, traj.ramp + traj.period, n_ramp + _VALIDATE_SAMPLES + 1)
    return t, traj.sample(t).x, traj.phase(t)[0]


def validate_box(
    traj: Trajectory, *, box: tuple[float, float, float, float], margin: float = 0.02
) -> None:
    """Check that a path is feasible for a Cartesian gantry whose hand reaches the rectangle
    ``box = (x_lo, x_hi, y_lo, y_hi)`` (m): every point (sampled as :func:`validate`
    does) at least ``margin`` (m, >= 0) inside it. A gantry has no singularity.

    Raises
    ------
    TrajectoryError
        If a point leaves the rectangle shrunk by ``margin`` ("leaves the workspace"), or
        the shrunk rectangle is empty.
    """
    if not isinstance(traj, Trajectory):
        raise TrajectoryError(f"validate_box() needs a Trajectory; got {type(traj).__name__}")
    margin = _non_negative("validate_box", "margin", margin)
    x_lo, x_hi, y_lo, y_hi = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x_lo, x_hi, y_lo, y_hi)):
        raise TrajectoryError(f"the gantry's workspace {box!r} must be finite")
    lo = np.array([x_lo + margin, y_lo + margin])
    hi = np.array([x_hi - margin, y_hi - margin])
    reach = (
        f"x in [{lo[0]:.4f}, {hi[0]:.4f}] m, y in [{lo[1]:.4f}, {hi[1]:.4f}] m "
        f"(margin = {margin:.4g} m)"
    )
    if np.any(lo >= hi):
        raise TrajectoryError(f"the gantry's reachable workspace is empty: {reach}")
    t, x, phi = _validation_samples(traj)
    excess = np.max(np.maximum(x - hi, lo - x), axis=1)
    i = int(np.argmax(excess))
    if excess[i] > 0.0:
        raise TrajectoryError(
            f"trajectory {traj.name!r} leaves the workspace at t = {t[i]:.3f} s (phase "
            f"{math.fmod(phi[i], 2.0 * math.pi):.3f} rad): point ({x[i, 0]:.4f}, "
            f"{x[i, 1]:.4f}) m is {excess[i]:.4f} m outside the gantry's reach {reach}",
            PATH_OUTSIDE_REACH,
            {
                "x_m": float(x[i, 0]),
                "y_m": float(x[i, 1]),
                "outside_m": float(excess[i]),
                "shape": "rectangle",
            },
        )


def validate(traj: Trajectory, *, l1: float, l2: float, a_t: float, margin: float = 0.02) -> None:
    """Check that a path is feasible for a 2-link planar arm with its base at the origin.

    The path is sampled densely over the ramp and one full period after it: 4000 samples
    per period, plus proportionally many (at most 40000) during the ramp.

    Parameters
    ----------
    traj : Trajectory
        Path to check.
    l1, l2 : float
        Link lengths (m), > 0.
    a_t : float
        Half-width of the free, restoring and transitional regions around the path (m),
        >= 0: any singularity must lie beyond it, in the safety-stop region.
    margin : float
        Extra clearance (m), >= 0.

    Raises
    ------
    TrajectoryError
        If a point leaves the reachable annulus
        ``|l1 − l2| + margin <= ‖x‖ <= l1 + l2 − margin`` ("leaves the workspace"), or a
        singular circle ``‖x‖ = l1 + l2`` or ``‖x‖ = |l1 − l2|`` (the base point when
        ``l1 = l2``) is closer than ``a_t + margin`` to the path ("singularity").
    """
    if not isinstance(traj, Trajectory):
        raise TrajectoryError(f"validate() needs a Trajectory; got {type(traj).__name__}")
    l1 = _positive("validate", "l1", l1)
    l2 = _positive("validate", "l2", l2)
    a_t = _non_negative("validate", "a_t", a_t)
    margin = _non_negative("validate", "margin", margin)
    reach, inner = l1 + l2, abs(l1 - l2)
    r_lo, r_hi = inner + margin, reach - margin
    arm = f"l1 = {l1:.4g} m, l2 = {l2:.4g} m, margin = {margin:.4g} m"
    if r_lo >= r_hi:
        raise TrajectoryError(f"the reachable workspace is empty for {arm}")

    t, x, phi = _validation_samples(traj)
    r = np.hypot(x[:, 0], x[:, 1])

    def where(i: int) -> str:
        return (
            f"at t = {t[i]:.3f} s (phase {math.fmod(phi[i], 2.0 * math.pi):.3f} rad): "
            f"point ({x[i, 0]:.4f}, {x[i, 1]:.4f}) m is {r[i]:.4f} m from the base"
        )

    excess = np.maximum(r - r_hi, r_lo - r)
    i = int(np.argmax(excess))
    if excess[i] > 0.0:
        raise TrajectoryError(
            f"trajectory {traj.name!r} leaves the workspace {where(i)}, {excess[i]:.4f} m "
            f"outside the reachable annulus [{r_lo:.4f}, {r_hi:.4f}] m ({arm})",
            PATH_OUTSIDE_REACH,
            {
                "x_m": float(x[i, 0]),
                "y_m": float(x[i, 1]),
                "outside_m": float(excess[i]),
                "from_base_m": float(r[i]),
                "shape": "annulus",
            },
        )

    clearance = a_t + margin
    d_outer = reach - r
    d_inner = np.abs(r - inner)
    i_out, i_in = int(np.argmin(d_outer)), int(np.argmin(d_inner))
    if d_outer[i_out] <= d_inner[i_in]:
        i, dist, edge = i_out, float(d_outer[i_out]), "outer"
        which = f"outer-reach singularity ‖x‖ = l1 + l2 = {reach:.4f} m"
    else:
        i, dist = i_in, float(d_inner[i_in])
        edge = "base" if inner == 0.0 else "inner"
        which = (
            "base-point singularity ‖x‖ = 0 (l1 = l2)"
            if inner == 0.0
            else f"inner-reach singularity ‖x‖ = |l1 − l2| = {inner:.4f} m"
        )
    if dist < clearance:
        raise TrajectoryError(
            f"trajectory {traj.name!r} comes within {dist:.4f} m of the {which} {where(i)}; "
            f"a singularity must be at least a_t + margin = {clearance:.4f} m from the path "
            f"(a_t = {a_t:.4g} m, margin = {margin:.4g} m) so that it lies in the "
            f"safety-stop region, not in the free, restoring or transitional region",
            PATH_NEAR_SINGULARITY,
            {
                "distance_m": dist,
                "clearance_m": clearance,
                "edge": edge,
                "x_m": float(x[i, 0]),
                "y_m": float(x[i, 1]),
            },
        )


# --------------------------------------------------------------------------- registry


class _Geometry(Protocol):
    """What :func:`build_trajectory` needs of an exercise (``controller.protocol.Exercise``)."""

    def path(self) -> Trajectory: ...


def build_trajectory(exercise: _Geometry) -> Trajectory:
    """The path of a session's exercise (the wire's ``Exercise``): the one geometry the rig,
    the server's metrics and the 3D view share. Raises :class:`TrajectoryError` for
    impossible sizes."""
    return exercise.path()


TRAJECTORIES: dict[str, type[Trajectory]] = {
    "circle": Circle,
    "ellipse": Ellipse,
    "line": Line,
    "figure8": FigureEight,
}


def make_trajectory(name: str, **kwargs: Any) -> Trajectory:
    """Build a registered trajectory by name.

    Parameters
    ----------
    name : str
        One of the keys of :data:`TRAJECTORIES`.
    **kwargs
        Parameters of that trajectory class.

    Raises
    ------
    TrajectoryError
        For an unknown name, an unknown parameter or an invalid value.
    """
    cls = TRAJECTORIES.get(name)
    if cls is None:
        raise TrajectoryError(
            f"unknown trajectory {name!r}; valid names: {', '.join(sorted(TRAJECTORIES))}"
        )
    params = inspect.signature(cls).parameters
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        raise TrajectoryError(
            f"unknown parameter(s) {', '.join(unknown)} for trajectory {name!r}; "
            f"valid parameters: {', '.join(params)}"
        )
    return cls(**kwargs)
