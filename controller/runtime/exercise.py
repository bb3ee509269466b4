"""From the wire's :class:`~controller.protocol.Exercise` to what the loop reads every tick.

A session's plan is: a minimum-jerk approach from wherever the hand is to the start of the
path, the path itself (which starts at rest and ramps up), and a smooth stop: over the last
``ramp`` seconds the path's clock slows to zero, so the desired point comes to rest on the
path instead of vanishing. All times are exercise time ``τ`` (the law's clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.protocol.messages import Exercise
from controller.sim.trajectories import (
    Circle,
    Ellipse,
    FigureEight,
    Line,
    Trajectory,
    TrajectorySample,
    validate,
)

Vec = NDArray[np.float64]
APPROACH_SPEED = 0.05  # m/s, average speed of the approach move
APPROACH_MIN = 1.0  # s


def build_trajectory(ex: Exercise) -> Trajectory:
    """The path of an exercise (raises ``TrajectoryError`` for impossible sizes)."""
    c = ex.center
    if ex.kind == "circle":
        return Circle(center=c, radius=ex.size[0], period=ex.period)
    if ex.kind == "ellipse":
        return Ellipse(center=c, semi_axes=ex.size, angle=ex.angle, period=ex.period)
    if ex.kind == "line":
        u = np.array([math.cos(ex.angle), math.sin(ex.angle)]) * ex.size[0]
        start = (c[0] - float(u[0]), c[1] - float(u[1]))
        end = (c[0] + float(u[0]), c[1] + float(u[1]))
        return Line(start=start, end=end, period=ex.period)
    return FigureEight(center=c, width=ex.size[0], height=ex.size[1], period=ex.period)


def _minimum_jerk(u: float) -> tuple[float, float, float]:
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u = max(0.0, u)
    return (
        u**3 * (10.0 + u * (-15.0 + 6.0 * u)),
        30.0 * u**2 * (1.0 - u) ** 2,
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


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
        distance = float(np.linalg.norm(self.path_start - self.start))
        self.approach = 0.0 if distance < 1e-4 else max(APPROACH_MIN, distance / APPROACH_SPEED)
        if exercise.duration is not None:
            path_time = exercise.duration
        elif exercise.repetitions is not None:
            path_time = trajectory.ramp + exercise.repetitions * trajectory.period
        else:
            path_time = math.inf
        self.stop_ramp = max(trajectory.ramp, 0.5)
        self.path_time = path_time
        self.end = self.approach + path_time + 0.5 * self.stop_ramp

    def complete(self, tau: float) -> bool:
        """True once the desired point has come to rest at the end of the exercise."""
        return tau >= self.end

    def _path_clock(self, s: float) -> tuple[float, float, float]:
        """Path time ``g(s)`` and its derivatives for plan time ``s`` after the approach."""
        if not math.isfinite(self.path_time) or s <= self.path_time - self.stop_ramp:
            return s, 1.0, 0.0
        start = self.path_time - self.stop_ramp
        u = min(1.0, (s - start) / self.stop_ramp)
        u2 = u * u
        smooth = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
        dsmooth = 30.0 * u2 * (1.0 - u) ** 2
        integral = u2 * u2 * (2.5 + u * (-3.0 + u))
        g = start + self.stop_ramp * (u - integral)
        return g, 1.0 - smooth, -dsmooth / self.stop_ramp

    def at(self, tau: float) -> Desired1:
        """The desired point at exercise time ``tau`` (s)."""
        if tau < self.approach:
            s, ds, dds = _minimum_jerk(tau / self.approach)
            d = self.path_start - self.start
            return Desired1(
                self.start + d * s, d * (ds / self.approach), d * (dds / self.approach**2)
            )
        g, gd, gdd = self._path_clock(tau - self.approach)
        sample: TrajectorySample = self.trajectory.sample(np.array([g]))
        x, v, a = sample.x[0], sample.xd[0], sample.xdd[0]
        return Desired1(x, v * gd, a * gd * gd + v * gdd)


def check_exercise(exercise: Exercise, *, l1: float, l2: float, a_t: float) -> Trajectory:
    """Build and validate an exercise's path for an arm and a TS-SR radius; raises
    ``TrajectoryError`` with the reason when it leaves the workspace or brings a singularity
    inside TS-SR."""
    trajectory = build_trajectory(exercise)
    validate(trajectory, l1=l1, l2=l2, a_t=a_t)
    return trajectory
