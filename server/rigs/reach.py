"""Whether an exercise's path fits the reach of the rig it is for (a two-link arm's annulus or
an xy gantry's rectangle), as the rig will check it when configured: the server refuses a
path the rig would refuse before a session is created."""

from __future__ import annotations

from controller.protocol.messages import Exercise, ExerciseProblem, exercise_issue
from server.errors import DomainError, problem_type
from server.ports import BridgePort
from server.rigs.router import RigGeometry, geometry_of


def check_reach(bridge: BridgePort | None, rig_id: str, exercise: Exercise, a_t: float) -> None:
    """A path the rig would refuse (outside its own annulus or rectangle, with the patient's
    ``a_t``, m) is a 422 naming the problem, before a session is created; a rig whose status
    the server has not heard yet is left to check it itself."""
    live = bridge.live.get(rig_id) if bridge is not None else None
    status = live.status if live is not None else None
    if status is None:
        return
    problem = path_issue(exercise, geometry_of(status), a_t)
    if problem is not None:
        raise exercise_refused(422, f"exercise: {problem.detail}", problem)


def exercise_refused(status: int, message: str, problem: ExerciseProblem) -> DomainError:
    """A refused exercise as a problem of its own type (``urn:rehab:problem:<code>``) with
    the problem's ``code`` and ``values`` (SI) beside the words, for the page to say it in
    its own."""
    return DomainError(
        status,
        message,
        type=problem_type(problem.code),
        extra={"code": problem.code, "values": problem.values},
    )


def path_issue(exercise: Exercise, geometry: RigGeometry, a_t: float) -> ExerciseProblem | None:
    """What keeps ``exercise`` off the rig of ``geometry`` for a patient whose TS-SR radius is
    ``a_t`` (m), or ``None``: ``controller.protocol.exercise_issue``, what the rig runs. A
    two-link arm with the rig's links (the path ``margin_m`` inside the annulus, its singular
    edges ``a_t + margin_m`` away); an xy gantry with its rectangle (the path ``margin_m``
    inside it: its edges are travel limits, not singularities). An xy rig that does not
    report its rectangle is left to the rig's own check."""
    if geometry.kinematics == "two-link":
        assert geometry.l1_m is not None and geometry.l2_m is not None
        return exercise_issue(exercise, l1=geometry.l1_m, l2=geometry.l2_m, a_t=a_t)
    box = geometry.workspace_m
    if box is None:
        return None
    workspace = (box.x_lo_m, box.x_hi_m, box.y_lo_m, box.y_hi_m)
    return exercise_issue(exercise, a_t=a_t, workspace=workspace)
