"""exercise_problem on an xy gantry's rectangle (issue 21): a path is accepted exactly when it
stays 2 cm inside the reach, with no singularity check; the two-link default is unchanged."""

from __future__ import annotations

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.protocol.messages import WORKSPACE, Exercise, exercise_problem

BOX = (-0.25, 0.25, 0.25, 0.65)
MARGIN = 0.02


def _circle(center: tuple[float, float], radius: float, period: float) -> Exercise:
    """A circle built without the wire's own check (which is the 2-link arm's)."""
    return Exercise.model_construct(center=center, size=(radius, radius), period=period, angle=0.0)


@settings(max_examples=150, deadline=None)
@given(
    st.floats(-0.3, 0.3),
    st.floats(0.2, 0.7),
    st.floats(0.02, 0.2),
)
def test_a_circle_is_accepted_exactly_when_it_stays_2_cm_inside(
    cx: float, cy: float, radius: float
) -> None:
    inside = min(
        cx - radius - BOX[0], BOX[1] - cx - radius, cy - radius - BOX[2], BOX[3] - cy - radius
    )
    assume(abs(inside - MARGIN) > 1e-4)  # not on the edge, where sampling decides
    ex = _circle((cx, cy), radius, 20.0)
    problem = exercise_problem(ex, workspace=BOX, a_t=0.05)
    if inside > MARGIN:
        assert problem == ""
    else:
        assert "leaves the workspace" in problem and "gantry's reach" in problem


def test_the_gantry_check_knows_no_arm_and_the_default_is_the_arm() -> None:
    """A path through the 2-link arm's base (a singularity there, beyond its reach) is fine
    on a gantry that reaches it; without a workspace the arm's check is as before."""
    ex = _circle((0.0, 0.1), 0.05, 10.0)
    assert exercise_problem(ex, workspace=(-0.2, 0.2, 0.0, 0.3), a_t=0.05) == ""
    arm = exercise_problem(ex, a_t=0.05)
    assert arm == exercise_problem(ex, l1=WORKSPACE.l1, l2=WORKSPACE.l2, a_t=0.05) != ""


def test_the_speed_limit_holds_on_a_gantry_too() -> None:
    ex = _circle((0.0, 0.45), 0.15, 1.0)
    problem = exercise_problem(ex, workspace=BOX, max_speed=0.3)
    assert "peak speed" in problem
