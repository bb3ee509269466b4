"""The loop cannot die (issue 8): whatever raises in a tick, in the exercise or in a command
handler is latched as a fault at the loop's edge, the rig goes to its safe state, and the
ticks go on so commands still answer. A watchdog thread removes motor power if they stop."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from controller.paths.trajectories import TrajectoryError
from controller.protocol import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
)
from controller.protocol import telemetry as tm
from controller.runtime.core import ControlCore, State
from controller.runtime.exercise import PLAN_C, ExercisePlan, check_exercise
from controller.runtime.limits import RuntimeLimits
from controller.runtime.loop import FixedRateLoop
from tests.runtime.test_bumpless import LoggingRig, make_core, start


def state(core: ControlCore) -> State:
    """The core's state, read afresh (mypy would narrow ``core.state`` across ticks)."""
    return core.state


def powered(rig: Any) -> bool:
    return bool(rig.enabled)


def drain(core: ControlCore) -> list[Any]:
    out = []
    while not core.outbox.empty():
        out.append(core.outbox.get())
    return out


def short(duration: float, kind: str = "circle") -> Exercise:
    """An exercise the wire refuses, built without validation (what a bug could pass on)."""
    return Exercise.model_construct(
        **{**Exercise().model_dump(), "kind": kind, "duration": duration}
    )


@pytest.mark.parametrize("kind", ["circle", "ellipse", "line", "figure8"])
@pytest.mark.parametrize("duration", [0.5, 5e-324, 0.999])
def test_a_sub_second_exercise_is_refused_by_the_rig_and_its_plan_is_safe_anyway(
    kind: str, duration: float
) -> None:
    """The red team's case: ``duration`` < 1 s killed the loop with ``TrajectoryError``."""
    with pytest.raises(TrajectoryError, match="duration"):
        check_exercise(short(duration, kind), l1=0.4, l2=0.4, a_t=0.1)
    ex = short(duration, kind)
    plan = ExercisePlan(ex, ex.path(), np.array([0.0, 0.45]))
    for tau in np.linspace(0.0, plan.end + 1.0, 200):
        d = plan.at(float(tau))
        assert np.all(np.isfinite(d.x)) and np.all(np.isfinite(d.xd))
    assert plan.complete(plan.end)


def test_the_rig_refuses_a_sub_second_exercise_on_the_bus_with_its_reason() -> None:
    core, _ = make_core()
    request = ConfigRequest.model_construct(
        request_id="short", exercise=short(0.5), params=None, ramp_s=2.0, user="", v=1
    )
    core.submit_config(request)
    core.tick()
    acks = [m for m in drain(core) if isinstance(m, ConfigAck)]
    assert not acks[0].accepted and "duration" in acks[0].reason
    assert core.exercise == Exercise()


@pytest.mark.parametrize("where", ["python plan", "compiled step"])
def test_an_exception_in_the_exercise_latches_a_fault_and_the_ticks_go_on(
    where: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    core, rig = make_core()
    start(core)
    for _ in range(300):
        core.tick()
    assert core.plan is not None

    def broken(*args: Any) -> Any:
        raise TrajectoryError("t must be >= 0 s")

    if where == "python plan":  # a path of another form, sampled in Python
        core.plan.packed = None
        core.plan.desired = broken  # type: ignore[method-assign,assignment]
    else:
        monkeypatch.setattr(core, "_session_step", broken)  # the rig's compiled tick
    ticks, writes = core.ticks, len(rig.log)
    for _ in range(200):
        core.tick()
    assert core.ticks == ticks + 200 and len(rig.log) == writes + 200
    assert state(core) is State.STOPPED and "TrajectoryError" in core.stop_reason
    assert core.fault_detail and core.counters.tick_errors == 1
    events = [m for m in drain(core) if isinstance(m, Event) and m.kind == "fault"]
    assert events and "internal error" in events[0].detail
    # The stop fades in from the applied torque, then holds: damping, power still on.
    assert powered(rig) and rig.steps(writes).max() < 1.5
    # Commands still answer, and a reset brings the rig back.
    core.submit_command(Command(command_id="r", kind="reset"))
    core.tick()
    acks = [m for m in drain(core) if isinstance(m, CommandAck)]
    assert acks and acks[-1].accepted and state(core) is State.IDLE


def test_an_exception_in_a_command_handler_is_refused_and_latched() -> None:
    core, _ = make_core()

    def broken(session_id: str) -> None:
        raise RuntimeError("journal disk full")

    core._start_session = broken  # type: ignore[method-assign]
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    core.submit_command(Command(command_id="r", kind="reset"))
    core.tick()
    acks = {m.command_id: m for m in drain(core) if isinstance(m, CommandAck)}
    assert not acks["s"].accepted and "journal disk full" in acks["s"].reason
    assert core.counters.tick_errors == 1 and core.counters.faults == 1
    assert acks["r"].accepted  # the next request in the inbox was still served
    assert state(core) is State.IDLE
    core.tick()
    assert core.ticks == 2


class FailingRig(LoggingRig):
    """A simulated rig whose driver can fail on read or write (the only fake: a rig)."""

    fail_read = False
    fail_write = False
    block_read = 0.0

    def read(self) -> Any:
        if self.block_read:
            time.sleep(self.block_read)
        if self.fail_read:
            raise OSError("encoder bus timeout")
        return super().read()

    def write(self, tau: Any) -> None:
        if self.fail_write:
            raise OSError("amplifier fault")
        super().write(tau)


def failing_core() -> tuple[ControlCore, FailingRig]:
    core, rig = make_core()
    failing = FailingRig(rig.plant, rig.patient, rig.exercise)
    core = ControlCore("rig-f", failing, core.params, core.exercise)
    core.warm_up()
    failing.enable()
    return core, failing


@pytest.mark.parametrize("where", ["read", "write"])
def test_a_rig_that_fails_is_switched_off_and_the_ticks_go_on(where: str) -> None:
    core, rig = failing_core()
    start(core)
    for _ in range(100):
        core.tick()
    setattr(rig, f"fail_{where}", True)
    for _ in range(50):
        core.tick()
    assert core.ticks == 150
    assert state(core) is State.STOPPED and core.torque_off and not rig.enabled
    assert f"rig {where} failed" in core.stop_reason
    setattr(rig, f"fail_{where}", False)
    for _ in range(5):
        core.tick()
    assert not powered(rig)
    assert rig.log[-1].tolist() == [0.0, 0.0]  # torque off writes zero
    core.submit_command(Command(command_id="r", kind="reset"))
    core.tick()
    assert state(core) is State.IDLE and powered(rig) and not core.torque_off


@pytest.mark.parametrize("where", ["python plan", "compiled step"])
def test_a_law_fault_is_latched_from_the_compiled_step(where: str) -> None:
    """The compiled step's fault code (non-finite input) is read every tick and latched,
    whether the desired point came from the Python plan or the compiled one."""
    core, rig = make_core()
    start(core)
    for _ in range(200):
        core.tick()
    assert core.plan is not None and core.plan.packed is not None
    if where == "python plan":
        real = core.plan.desired

        def nan_point(tau: float) -> Any:
            return (math.nan, math.nan, *real(tau)[2:])

        core.plan.packed = None
        core.plan.desired = nan_point  # type: ignore[method-assign]
    else:  # a corrupted plan: the path's centre is NaN
        core.plan.packed = core.plan.packed.copy()
        core.plan.packed[PLAN_C] = math.nan
    core.tick()
    assert state(core) is State.STOPPED and "law fault 1" in core.stop_reason
    for _ in range(50):
        core.tick()
    assert np.all(np.isfinite(np.array(rig.log)))
    assert core.counters.tick_errors == 0  # a fault code, not an exception
    core._flush()
    flags = np.concatenate([f.samples["flags"] for f, _ in core.handoff])
    assert flags.size == core.seq  # every tick left its sample
    assert flags[-1] & tm.FLAG_FAULT and flags[-1] & tm.FLAG_STOPPED


def test_the_watchdog_removes_power_when_the_ticks_stop() -> None:
    core, rig = failing_core()
    core.limits = RuntimeLimits(watchdog_s=0.05)
    loop = FixedRateLoop(core, 1000.0, manage_gc=False)
    loop.watchdog.timeout_s = 0.05
    loop.start()
    try:
        deadline = time.monotonic() + 5.0
        while core.ticks < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert powered(rig)
        rig.block_read = 0.5  # the tick hangs in the driver
        deadline = time.monotonic() + 5.0
        while powered(rig) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not powered(rig) and loop.watchdog.trips == 1
        events = [m for m in drain(core) if isinstance(m, Event)]
        assert any(e.kind == "fault" and "watchdog" in e.detail for e in events)
        rig.block_read = 0.0
        ticks = core.ticks
        deadline = time.monotonic() + 5.0
        while core.ticks < ticks + 20 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert state(core) is State.STOPPED and core.torque_off  # latched on the next tick
    finally:
        loop.stop()
        loop.join(2.0)
    assert loop.errors == 0 and not loop.is_alive()


# ------------------------------------------------------------------ property


_FLOAT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1.0, 1.0),
    st.sampled_from([0.0, 5e-324, -5e-324, 0.5, 1.0, 2.0]),
)
_EXERCISE = st.builds(
    lambda kind, cx, cy, sx, sy, angle, period, reps, duration: Exercise.model_construct(
        kind=kind,
        center=(cx, cy),
        size=(sx, sy),
        angle=angle,
        period=period,
        repetitions=reps,
        duration=duration,
        v=1,
    ),
    st.sampled_from(["circle", "ellipse", "line", "figure8"]),
    st.one_of(st.just(0.0), _FLOAT),
    st.one_of(st.just(0.45), _FLOAT),
    st.one_of(st.just(0.1), _FLOAT),
    st.one_of(st.just(0.1), _FLOAT),
    st.one_of(st.just(0.0), _FLOAT),
    st.one_of(st.just(8.0), st.floats(-10.0, 200.0), _FLOAT),
    st.one_of(st.none(), st.integers(-5, 2000)),
    st.one_of(st.none(), _FLOAT, st.floats(0.0, 5.0)),
)
_ACTION = st.one_of(
    st.tuples(st.just("command"), st.sampled_from(["start", "stop", "estop", "reset"])),
    st.tuples(st.just("exercise"), _EXERCISE),
    st.tuples(st.just("ramp"), st.one_of(_FLOAT, st.floats(0.0, 40.0))),
    st.tuples(st.just("a_h"), st.one_of(_FLOAT, st.floats(0.0, 0.2))),
)


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    phases=(Phase.explicit, Phase.generate),
    suppress_health_check=[HealthCheck.too_slow],
)
@given(actions=st.lists(st.tuples(_ACTION, st.integers(1, 400)), min_size=1, max_size=8))
def test_random_exercises_and_commands_never_stop_the_ticks(
    actions: list[tuple[tuple[str, Any], int]],
) -> None:
    """Random (often invalid, unvalidated) exercises, parameters and commands through the
    real ControlCore on the simulated rig: every tick runs and writes a finite torque, every
    command and configuration request gets its answer."""
    core, rig = make_core()
    sent_cmd = sent_cfg = 0
    for n, ((kind, value), wait) in enumerate(actions):
        if kind == "command":
            core.submit_command(Command(command_id=f"c{n}", kind=value, session_id=f"s{n}"))
            sent_cmd += 1
        else:
            if kind == "exercise":
                request = ConfigRequest.model_construct(
                    request_id=f"r{n}", exercise=value, params=None, ramp_s=1.0, user="", v=1
                )
            elif kind == "ramp":
                request = ConfigRequest.model_construct(
                    request_id=f"r{n}",
                    exercise=None,
                    params=_region(a_h=0.01),
                    ramp_s=value,
                    user="",
                    v=1,
                )
            else:
                request = ConfigRequest.model_construct(
                    request_id=f"r{n}",
                    exercise=None,
                    params=_region(a_h=value),
                    ramp_s=0.5,
                    user="",
                    v=1,
                )
            core.submit_config(request)
            sent_cfg += 1
        for _ in range(wait):
            ticks = core.ticks
            core.tick()
            assert core.ticks == ticks + 1
    core.tick()
    out = drain(core)
    assert len([m for m in out if isinstance(m, CommandAck)]) == sent_cmd
    assert len([m for m in out if isinstance(m, ConfigAck)]) == sent_cfg
    tau = np.array(rig.log)
    assert len(tau) == core.ticks and np.all(np.isfinite(tau))
    assert core.counters.tick_errors == 0, core.stop_reason


def _region(**values: Any) -> Any:
    from controller.protocol import RegionParams

    return RegionParams.model_construct(**values)


def test_a_thread_raising_inside_the_core_cannot_kill_the_loop() -> None:
    """The loop's own last-resort catch: even an exception escaping ``tick`` (here raised by
    a broken ``tick`` itself) is counted, power goes off and the loop keeps its period."""
    core, rig = make_core()
    loop = FixedRateLoop(core, 1000.0, manage_gc=False)
    real_tick = core.tick
    calls = {"n": 0}
    lock = threading.Lock()

    def flaky() -> None:
        with lock:
            calls["n"] += 1
            n = calls["n"]
        if n == 30:
            raise RuntimeError("bug in tick")
        real_tick()

    core.tick = flaky  # type: ignore[method-assign]
    loop.start()
    try:
        deadline = time.monotonic() + 5.0
        while calls["n"] < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        loop.stop()
        loop.join(2.0)
    assert calls["n"] >= 100 and loop.errors == 1
    assert not powered(rig) and core.torque_off
