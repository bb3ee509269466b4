"""Why an exercise is refused, for a machine (controller.protocol.messages.ExerciseProblem):
each cause has its code and the numbers it rests on, the same list for the wire, the server
and the dashboard; the rig's refusal carries it."""

from __future__ import annotations

import typing

import pytest

from controller.law.presets import SIM_DEFAULT
from controller.protocol import ConfigAck, ConfigRequest, Exercise, decode, encode
from controller.protocol.messages import (
    EXERCISE_PROBLEMS,
    ExerciseProblem,
    ExerciseProblemCode,
    exercise_issue,
    exercise_problem,
)
from controller.runtime.core import ControlCore
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import simulated_rig


def raw(**fields: object) -> Exercise:
    """An exercise built without the wire's own check (what a rig or the server is asked)."""
    return Exercise.model_construct(**(Exercise().model_dump() | fields))


#: (exercise, check's keywords, code, values expected (subset), words in the detail)
# fmt: off
CASES: list[tuple[Exercise, dict[str, object], str, dict[str, object], str]] = [
    (raw(center=(float("nan"), 0.45)), {}, "not-finite", {}, "finite numbers"),
    (raw(center=(3.0, 0.45)), {}, "coordinates-out-of-range", {"max_m": 2.0}, "±2 m"),
    (raw(size=(0.0, 0.1)), {}, "size-not-positive", {}, "positive"),
    (raw(period=0.5), {}, "period-out-of-range", {"period_s": 0.5, "min_s": 1.0}, "period"),
    (raw(duration=1.0), {}, "duration-out-of-range", {"min_s": 2.0}, "speed up"),
    (raw(repetitions=0), {}, "repetitions-out-of-range", {"min": 1, "max": 1000}, "[1, 1000]"),
    (raw(repetitions=1000, period=60.0), {}, "session-too-long", {"session_s": 60000.0},
     "longest session"),
    (raw(kind="spiral"), {}, "kind-unknown", {}, "'spiral'"),
    # 0.40 + 0.40 m links: the point (0, 0.85) m is 0.85 m from the base, 0.07 m past 0.78 m.
    (raw(center=(0.0, 0.75), size=(0.10, 0.10)), {}, "path-outside-reach",
     {"x_m": pytest.approx(0.0, abs=1e-3), "y_m": pytest.approx(0.85, abs=1e-3),
      "outside_m": pytest.approx(0.07, abs=1e-3), "shape": "annulus"}, "leaves the workspace"),
    # Inside the annulus but 3.5 cm from the outer edge with a_t = 5 cm (+ 2 cm margin).
    (raw(center=(0.0, 0.665), size=(0.10, 0.10)), {"a_t": 0.05}, "path-near-singularity",
     {"edge": "outer", "distance_m": pytest.approx(0.035, abs=1e-3),
      "clearance_m": pytest.approx(0.07)}, "outer-reach singularity"),
    (raw(center=(0.30, 0.45), size=(0.10, 0.10)),
     {"workspace": (-0.25, 0.25, 0.25, 0.65)}, "path-outside-reach",
     {"outside_m": pytest.approx(0.17, abs=1e-3), "shape": "rectangle"}, "gantry's reach"),
    # A 10 cm circle in 1 s: 2π · 0.1 = 0.628 m/s, past 0.5 m/s.
    (raw(period=1.0), {"max_speed": 0.5}, "path-too-fast",
     {"speed_m_s": pytest.approx(0.628, abs=0.01), "max_m_s": 0.5}, "peak speed"),
]
# fmt: on


@pytest.mark.parametrize(("ex", "kwargs", "code", "values", "words"), CASES)
def test_each_cause_has_its_code_numbers_and_words(
    ex: Exercise, kwargs: dict[str, object], code: str, values: dict[str, object], words: str
) -> None:
    issue = exercise_issue(ex, **kwargs)  # type: ignore[arg-type]
    assert issue is not None and issue.code == code, issue
    assert {k: issue.values.get(k) for k in values} == values
    assert words in issue.detail and exercise_problem(ex, **kwargs) == issue.detail  # type: ignore[arg-type]
    assert code in EXERCISE_PROBLEMS


def test_a_feasible_exercise_has_no_problem_and_every_code_is_listed_once() -> None:
    assert exercise_issue(Exercise()) is None and exercise_problem(Exercise()) == ""
    assert set(typing.get_args(ExerciseProblemCode)) == set(EXERCISE_PROBLEMS)
    assert {case[2] for case in CASES} | {"path-invalid"} == set(EXERCISE_PROBLEMS)


def test_the_rigs_refusal_carries_the_problem_over_the_wire() -> None:
    """A rig whose hand-speed limit makes the path too fast refuses the configuration with
    the problem's code and numbers, and they survive the wire's encoding."""
    core = ControlCore("rig-t", simulated_rig("passive"), SIM_DEFAULT, Exercise())
    core.warm_up()
    core.limits = RuntimeLimits(speed=0.10)  # the path may use half: 0.05 m/s
    core.submit_config(ConfigRequest(request_id="fast", exercise=Exercise(period=4.0)))
    core.tick()
    acks = []
    while not core.outbox.empty():
        message = core.outbox.get()
        if isinstance(message, ConfigAck):
            acks.append(message)
    [ack] = acks
    assert not ack.accepted and ack.problem is not None
    assert ack.problem.code == "path-too-fast" and ack.problem.values["max_m_s"] == 0.05
    assert ack.problem.detail == ack.reason
    back = decode("rehab/rig/rig-t/config/ack", encode(ack))
    assert isinstance(back, ConfigAck) and back.problem == ack.problem
    assert isinstance(back.problem, ExerciseProblem)
