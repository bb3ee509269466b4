"""From the wire's :class:`~controller.protocol.Exercise` to what the loop reads every tick.

A session's plan is: a minimum-jerk approach from wherever the hand is to the start of the
path, the path itself (which starts at rest and ramps up), and a smooth stop: over the last
``ramp`` seconds the path's clock slows to zero, so the desired point comes to rest on the
path instead of vanishing. All times are exercise time ``τ`` (the law's clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from controller.paths.trajectories import (
    Sample6,
    Trajectory,
    TrajectoryError,
    build_trajectory,
    ramped_phase,
)
from controller.protocol.messages import MAX_PATH_SPEED, Exercise, exercise_issue

__all__ = [
    "APPROACH_MIN",
    "APPROACH_SPEED",
    "N_PLAN",
    "Desired1",
    "ExercisePlan",
    "build_trajectory",  # re-exported: it lives with the trajectories
    "check_exercise",
    "desired_packed",
]

Vec = NDArray[np.float64]
APPROACH_SPEED = 0.05  # m/s, average speed of the approach move
APPROACH_MIN = 1.0  # s

# The plan as the compiled tick reads it (:attr:`ExercisePlan.packed`): approach (s), its
# start and displacement (m), path time (s, inf = open-ended), stop ramp (s), the path's
# phase rate (rad/s) and ramp (s), then its harmonics ``c, A₁, A₂`` (m).
PLAN_APPROACH, PLAN_START, PLAN_D, PLAN_PATH_TIME, PLAN_STOP_RAMP = 0, 1, 3, 5, 6
PLAN_OMEGA, PLAN_RAMP, PLAN_C, PLAN_A1, PLAN_A2 = 7, 8, 9, 11, 15
N_PLAN = 19


@numba.njit(cache=True)
def _minimum_jerk(u: float) -> tuple[float, float, float]:
    """Minimum-jerk profile at ``u`` in [0, 1] (clamped): ``s, s', s''``."""
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u = max(0.0, u)
    return (
        u**3 * (10.0 + u * (-15.0 + 6.0 * u)),
        30.0 * u**2 * (1.0 - u) ** 2,
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


@numba.njit(cache=True)
def _path_clock(path_time: float, stop_ramp: float, s: float) -> tuple[float, float, float]:
    """The path time ``g(s)`` (s) and its derivatives for plan time ``s`` (s) after the
    approach: ``s`` itself until the last ``stop_ramp`` (s) of ``path_time`` (s, inf for
    none), over which the path's clock slows smoothly to rest."""
    if not (path_time < math.inf) or s <= path_time - stop_ramp:
        return s, 1.0, 0.0
    start = path_time - stop_ramp
    if stop_ramp <= 0.0:
        return start, 0.0, 0.0
    u = min(1.0, max(0.0, (s - start) / stop_ramp))
    u2 = u * u
    smooth = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    dsmooth = 30.0 * u2 * (1.0 - u) ** 2
    integral = u2 * u2 * (2.5 + u * (-3.0 + u))
    return start + stop_ramp * (u - integral), 1.0 - smooth, -dsmooth / stop_ramp


@dataclass(frozen=True)
class Desired1:
    """The desired point at one exercise time: position and τ-derivatives (m, m/s, m/s²)."""

    x: Vec
    xd: Vec
    xdd: Vec


class ExercisePlan:
    """Approach, path and smooth stop of one session, sampled at exercise time ``τ``."""

    def __init__(self, exercise: Exercise, trajectory: Trajectory, start: Vec) -> None:
        self.exercise = exercise
        self.trajectory = trajectory
        self.start = np.asarray(start, dtype=float)
        self.path_start = trajectory.sample(np.array([0.0])).x[0]
        # plain floats for the loop's scalar path (:meth:`desired`)
        self._s0 = (float(self.start[0]), float(self.start[1]))
        self._d = (
            float(self.path_start[0] - self.start[0]),
            float(self.path_start[1] - self.start[1]),
        )
        distance = float(np.linalg.norm(self.path_start - self.start))
        self.approach = 0.0 if distance < 1e-4 else max(APPROACH_MIN, distance / APPROACH_SPEED)
        if exercise.duration is not None:
            path_time = exercise.duration
        elif exercise.repetitions is not None:
            path_time = trajectory.ramp + exercise.repetitions * trajectory.period
        else:
            path_time = math.inf
        # A path shorter than its slow-down (refused on the wire; kept safe here anyway)
        # slows down over its whole length: the path clock never runs backwards.
        self.stop_ramp = min(max(trajectory.ramp, 0.5), path_time)
        self.path_time = path_time
        self.end = self.approach + path_time + 0.5 * self.stop_ramp
        self.packed = self._pack()

    def _pack(self) -> Vec | None:
        """The plan for :func:`desired_packed` (``N_PLAN`` floats), or ``None`` when the path
        is not a sum of harmonics (:meth:`Trajectory.harmonics`): the loop then samples it in
        Python."""
        harmonics = self.trajectory.harmonics()
        if harmonics is None:
            return None
        c, a1, a2 = harmonics
        return np.array(
            [
                self.approach,
                *self._s0,
                *self._d,
                self.path_time,
                self.stop_ramp,
                self.trajectory.omega,
                self.trajectory.ramp,
                *c,
                *a1,
                *a2,
            ],
            dtype=np.float64,
        )

    def complete(self, tau: float) -> bool:
        """True once the desired point has come to rest at the end of the exercise."""
        return tau >= self.end

    def _path_clock(self, s: float) -> tuple[float, float, float]:
        """Path time ``g(s)`` and its derivatives for plan time ``s`` after the approach."""
        return _path_clock(self.path_time, self.stop_ramp, s)

    def desired(self, tau: float) -> Sample6:
        """The desired point at exercise time ``tau`` (s) as plain floats
        ``(x, y, ẋ, ẏ, ẍ, ÿ)`` (m, m/s, m/s²): the control loop's path, no numpy."""
        if tau < self.approach:
            s, ds, dds = _minimum_jerk(tau / self.approach)
            (s0, s1), (d0, d1) = self._s0, self._d
            a = self.approach
            v, acc = ds / a, dds / a**2
            return s0 + d0 * s, s1 + d1 * s, d0 * v, d1 * v, d0 * acc, d1 * acc
        g, gd, gdd = self._path_clock(tau - self.approach)
        x, y, v0, v1, a0, a1 = self.trajectory.sample_at(g)
        gd2 = gd * gd
        return x, y, v0 * gd, v1 * gd, a0 * gd2 + v0 * gdd, a1 * gd2 + v1 * gdd

    def at(self, tau: float) -> Desired1:
        """The desired point at exercise time ``tau`` (s), as arrays."""
        x, y, v0, v1, a0, a1 = self.desired(tau)
        return Desired1(np.array([x, y]), np.array([v0, v1]), np.array([a0, a1]))


@numba.njit(cache=True)
def desired_packed(P: Vec, tau: float) -> Sample6:
    """:meth:`ExercisePlan.desired` compiled, for the plan packed in ``P``: the desired point
    at exercise time ``tau`` (s), ``(x, y, ẋ, ẏ, ẍ, ÿ)`` (m, m/s, m/s²). The same formulas:
    the approach's minimum jerk, the stop's slowing path clock ``g``, the path's ramped phase
    ``φ`` and its harmonics. A non-finite ``tau`` gives NaN (the law then faults)."""
    approach = P[PLAN_APPROACH]
    d0, d1 = P[PLAN_D], P[PLAN_D + 1]
    if tau < approach:
        s, ds, dds = _minimum_jerk(tau / approach)
        v, acc = ds / approach, dds / approach**2
        return (
            P[PLAN_START] + d0 * s,
            P[PLAN_START + 1] + d1 * s,
            d0 * v,
            d1 * v,
            d0 * acc,
            d1 * acc,
        )
    g, gd, gdd = _path_clock(P[PLAN_PATH_TIME], P[PLAN_STOP_RAMP], tau - approach)
    if math.isnan(tau) or not math.isfinite(g):
        nan = math.nan
        return nan, nan, nan, nan, nan, nan
    phi, phid, phidd = ramped_phase(P[PLAN_OMEGA], P[PLAN_RAMP], g)
    # p(φ) = c + A₁ (cos φ, sin φ) + A₂ (cos 2φ, sin 2φ), and p', p''
    c1, s1 = math.cos(phi), math.sin(phi)
    c2, s2 = math.cos(2.0 * phi), math.sin(2.0 * phi)
    a00, a01, a10, a11 = P[PLAN_A1], P[PLAN_A1 + 1], P[PLAN_A1 + 2], P[PLAN_A1 + 3]
    b00, b01, b10, b11 = P[PLAN_A2], P[PLAN_A2 + 1], P[PLAN_A2 + 2], P[PLAN_A2 + 3]
    px = P[PLAN_C] + a00 * c1 + a01 * s1 + b00 * c2 + b01 * s2
    py = P[PLAN_C + 1] + a10 * c1 + a11 * s1 + b10 * c2 + b11 * s2
    dpx = -a00 * s1 + a01 * c1 + 2.0 * (-b00 * s2 + b01 * c2)
    dpy = -a10 * s1 + a11 * c1 + 2.0 * (-b10 * s2 + b11 * c2)
    ddpx = -(a00 * c1 + a01 * s1) - 4.0 * (b00 * c2 + b01 * s2)
    ddpy = -(a10 * c1 + a11 * s1) - 4.0 * (b10 * c2 + b11 * s2)
    # chain rule through φ(g) and g(τ)
    v0, v1 = dpx * phid, dpy * phid
    w0, w1 = ddpx * phid * phid + dpx * phidd, ddpy * phid * phid + dpy * phidd
    gd2 = gd * gd
    return px, py, v0 * gd, v1 * gd, w0 * gd2 + v0 * gdd, w1 * gd2 + v1 * gdd


def check_exercise(
    exercise: Exercise,
    *,
    l1: float = 0.0,
    l2: float = 0.0,
    a_t: float,
    speed_limit: float | None = None,
    workspace: tuple[float, float, float, float] | None = None,
) -> Trajectory:
    """Validate an exercise again on the rig, for its arm (links ``l1, l2``, m; or an xy
    gantry's ``workspace``, ``(x_lo, x_hi, y_lo, y_hi)`` m), its TS-SR radius ``a_t`` (m)
    and its hand-speed limit (m/s; the path may use at most half of it, and never more than
    the wire's :data:`MAX_PATH_SPEED`): the values, the session's length, the workspace,
    singularities outside TS-SR, the peak speed, and a dry run of the plan (approach, path,
    slow-down). Returns the path; raises ``TrajectoryError`` with the reason (its ``code``
    and ``values`` those of :class:`~controller.protocol.messages.ExerciseProblem`)."""
    max_speed = MAX_PATH_SPEED if speed_limit is None else min(MAX_PATH_SPEED, 0.5 * speed_limit)
    problem = exercise_issue(
        exercise, l1=l1, l2=l2, a_t=a_t, max_speed=max_speed, workspace=workspace
    )
    if problem is not None:
        raise TrajectoryError(problem.detail, problem.code, problem.values)
    trajectory = build_trajectory(exercise)
    plan = ExercisePlan(exercise, trajectory, trajectory.sample(np.array([0.0])).x[0])
    horizon = plan.end if math.isfinite(plan.end) else plan.approach + trajectory.ramp + 1.0
    for tau in np.linspace(0.0, horizon, 64):
        d = plan.at(float(tau))
        if not (np.all(np.isfinite(d.x)) and np.all(np.isfinite(d.xd))):
            raise TrajectoryError(f"the plan is not finite at exercise time {tau:.3f} s")
    return trajectory
