"""Whether an exercise's path fits the reach of the rig it is for (a two-link arm's annulus or
an xy gantry's rectangle), as the rig will check it when configured: the server refuses a
path the rig would refuse before a session is created."""

from __future__ import annotations

import math

import numpy as np

from controller.paths.trajectories import TrajectoryError
from controller.protocol.messages import Exercise, exercise_problem
from server.errors import DomainError
from server.ports import BridgePort
from server.rigs.router import Rectangle, RigGeometry, geometry_of

#: Samples per period of the box check (as ``controller.paths.trajectories.validate``).
BOX_SAMPLES = 4000


def check_reach(bridge: BridgePort | None, rig_id: str, exercise: Exercise, a_t: float) -> None:
    """A path the rig would refuse (outside its own annulus or rectangle, with the patient's
    ``a_t``, m) is a 422 naming the problem, before a session is created; a rig whose status
    the server has not heard yet is left to check it itself."""
    live = bridge.live.get(rig_id) if bridge is not None else None
    status = live.status if live is not None else None
    if status is None:
        return
    problem = path_problem(exercise, geometry_of(status), a_t)
    if problem:
        raise DomainError(422, f"exercise: {problem}")


def path_problem(exercise: Exercise, geometry: RigGeometry, a_t: float) -> str:
    """What keeps ``exercise`` off the rig of ``geometry`` for a patient whose TS-SR radius is
    ``a_t`` (m), or ``""``. A two-link arm: ``controller.protocol.exercise_problem`` with the
    rig's links (what the rig runs: the path ``margin_m`` inside the annulus, its singular
    edges ``a_t + margin_m`` away). An xy gantry: :func:`box_problem`, the path ``margin_m``
    inside the rectangle (its edges are travel limits, not singularities: ``a_t`` does not
    widen them); an xy rig that does not report its rectangle is left to the rig's check."""
    if geometry.kinematics == "two-link":
        assert geometry.l1_m is not None and geometry.l2_m is not None
        return exercise_problem(exercise, l1=geometry.l1_m, l2=geometry.l2_m, a_t=a_t)
    if geometry.workspace_m is None:
        return ""
    # Issue 21: once controller.protocol.exercise_problem takes the box (the runtime's side,
    # ``workspace=``), call it here instead, as for the arm; box_problem then goes.
    return box_problem(exercise, geometry.workspace_m, geometry.margin_m)


def box_problem(exercise: Exercise, box: Rectangle, clearance: float) -> str:
    """Where the path of ``exercise`` (over its ramp and one period after it, densely
    sampled) comes closer than ``clearance`` (m) to an edge of ``box`` or leaves it, or
    ``""``."""
    lo = (box.x_lo_m + clearance, box.y_lo_m + clearance)
    hi = (box.x_hi_m - clearance, box.y_hi_m - clearance)
    usable = f"x {lo[0]:.4f} to {hi[0]:.4f} m, y {lo[1]:.4f} to {hi[1]:.4f} m"
    if lo[0] >= hi[0] or lo[1] >= hi[1]:
        return f"the gantry's reach less {clearance:.4f} m from its edges is empty ({usable})"
    try:
        traj = exercise.path()
    except TrajectoryError as exc:
        return str(exc)
    n_ramp = min(math.ceil(BOX_SAMPLES * traj.ramp / traj.period), 10 * BOX_SAMPLES)
    t = np.linspace(0.0, traj.ramp + traj.period, n_ramp + BOX_SAMPLES + 1)
    x = traj.sample(t).x
    excess = np.maximum(
        np.maximum(lo[0] - x[:, 0], x[:, 0] - hi[0]), np.maximum(lo[1] - x[:, 1], x[:, 1] - hi[1])
    )
    i = int(np.argmax(excess))
    if excess[i] <= 0.0:
        return ""
    return (
        f"the path leaves the gantry's reach at t = {t[i]:.3f} s: point ({x[i, 0]:.4f}, "
        f"{x[i, 1]:.4f}) m is {excess[i]:.4f} m outside the rectangle {usable} "
        f"({clearance:.4f} m inside its edges)"
    )
