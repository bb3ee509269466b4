"""The controller core, tick by tick: state machine, watchdog, configuration, recording."""

from __future__ import annotations

import numpy as np
import pytest

from controller.law import radii
from controller.law.fast2dof import damping2, pack
from controller.law.presets import SIM_DEFAULT
from controller.protocol import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
    RegionParams,
)
from controller.protocol import telemetry as tm
from controller.runtime.core import ControlCore, State
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import simulated_rig
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM
from tests.runtime.conftest import FaultyRig

PARAMS = SIM_DEFAULT.replace(a_h=0.03)


def make_core(
    patient: str = "passive", *, quiet: bool = False, **limits: object
) -> tuple[ControlCore, FaultyRig]:
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0) if quiet else None
    rig = FaultyRig(simulated_rig(patient, plant=plant))
    core = ControlCore("rig-t", rig, PARAMS, Exercise(), limits=RuntimeLimits(**limits))  # type: ignore[arg-type]
    core.warm_up()
    rig.enable()
    return core, rig


def state_of(core: ControlCore) -> State:
    return core.state


def outbox(core: ControlCore) -> list[object]:
    items = []
    while not core.outbox.empty():
        items.append(core.outbox.get())
    return items


def start(core: ControlCore, session: str = "s-1") -> None:
    core.submit_command(Command(command_id="start", kind="start", session_id=session))
    core.tick()


def frames(core: ControlCore) -> np.ndarray:
    core._flush()
    return np.concatenate([f.samples for f, _ in core.handoff])


def test_idle_streams_and_a_session_runs_the_law() -> None:
    core, _ = make_core()
    for _ in range(100):
        core.tick()
    start(core)
    for _ in range(2000):
        core.tick()
    assert state_of(core) is State.RUNNING
    samples = frames(core)
    seq = samples["seq"].astype(np.int64)
    assert np.all(np.diff(seq) == 1)
    session = samples[samples["flags"] & tm.FLAG_SESSION != 0]
    assert session.size == 2001
    # The desired point moves along the exercise while the session runs.
    assert np.ptp(session["x_des"][:, 1]) > 0.05
    kinds = [type(m).__name__ for m in outbox(core)]
    assert "CommandAck" in kinds and "Event" in kinds


def test_start_is_refused_while_latched_and_reset_clears() -> None:
    core, _ = make_core()
    core.submit_command(Command(command_id="e", kind="estop"))
    core.tick()
    assert state_of(core) is State.ESTOP
    start(core)
    acks = [m for m in outbox(core) if isinstance(m, CommandAck)]
    assert acks[-1].kind == "start" and not acks[-1].accepted and "estop" in acks[-1].reason
    core.submit_command(Command(command_id="r", kind="reset"))
    core.tick()
    assert state_of(core) is State.IDLE
    start(core)
    assert state_of(core) is State.RUNNING


def test_emergency_stop_acts_on_the_next_tick_and_fades_into_braking() -> None:
    """The very next tick is in the emergency stop (flagged, an event out) and applies the
    torque of the tick before; the fade then ends in the braking torque: damping, model
    compensation and the person's force cancelled, plus the stop's escalated damping."""
    core, rig = make_core()
    start(core)
    for _ in range(1500):
        core.tick()
    core.submit_command(Command(command_id="e", kind="estop"))
    core.tick()
    assert state_of(core) is State.ESTOP
    blend = core._blend
    assert blend is not None and blend.ticks >= round(core.limits.estop_fade_s / core.dt)
    for _ in range(blend.ticks):
        core.tick()
    assert core._blend is None and core.brake.release is None
    samples = frames(core)
    estop = samples[samples["flags"] & tm.FLAG_ESTOP != 0]
    assert len(estop) == blend.ticks + 1
    first = int(np.flatnonzero(samples["flags"] & tm.FLAG_ESTOP)[0])
    np.testing.assert_allclose(samples["tau"][first], samples["tau"][first - 1], atol=1e-5)
    last = estop[-1]
    inp = np.zeros(12)
    inp[0:2], inp[2:4], inp[4:6] = last["q"], last["qd"], last["f_h"]
    b0, b1 = damping2(pack(PARAMS, rig.arm), inp, core.theta, True)
    jac = core.arm.jacobian(np.asarray(last["q"], dtype=float))
    extra = -core.brake.damping * jac.T @ (jac @ np.asarray(last["qd"], dtype=float))
    np.testing.assert_allclose(last["tau"], np.array([b0, b1]) + extra, atol=1e-3)
    events = [m for m in outbox(core) if isinstance(m, Event)]
    assert any(e.kind == "emergency_stop" for e in events)


@pytest.mark.parametrize(
    ("spoil", "reason"),
    [
        ("nan", "non-finite sensor data"),
        ("stale", "stale sensor data"),
        ("force", "force limit"),
    ],
)
def test_watchdog_faults_end_in_a_damping_stop_with_an_event(spoil: str, reason: str) -> None:
    core, rig = make_core()
    start(core)
    for _ in range(500):
        core.tick()
    if spoil == "nan":
        rig.nan = True
    elif spoil == "stale":
        rig.freeze_stamp = rig.inner.time
    else:
        rig.extra_force = np.array([120.0, 0.0])
    for _ in range(20):
        core.tick()
    assert state_of(core) is State.STOPPED
    assert core.stop_reason == reason
    events = [m for m in outbox(core) if isinstance(m, Event)]
    stop = [e for e in events if e.kind in ("fault", "safety_stop")]
    assert stop and stop[-1].detail == reason and "q" in stop[-1].snapshot
    last = frames(core)[-1]
    assert last["flags"] & tm.FLAG_STOPPED and last["k_p"] == 0.0
    assert np.all(np.isfinite(last["tau"]))


def test_speed_limit_stops() -> None:
    core, _ = make_core()
    # The exercise itself moves at about 0.08 m/s; a rig would refuse it with this limit,
    # so the limit is lowered after the check.
    core.limits = RuntimeLimits(speed=0.05)
    start(core)
    for _ in range(6000):
        core.tick()
        if core.state is not State.RUNNING:
            break
    assert state_of(core) is State.STOPPED
    assert core.stop_reason == "speed limit"
    events = [m for m in outbox(core) if isinstance(m, Event) and m.kind == "safety_stop"]
    assert events and events[0].detail == "speed limit"


def test_lost_link_stops_after_the_grace_period() -> None:
    core, _ = make_core(link_grace_s=0.1)
    core.server_presence(True)
    start(core)
    for _ in range(50):
        core.tick()
    core.server_presence(False)
    for _ in range(99):
        core.tick()
    assert state_of(core) is State.RUNNING
    for _ in range(5):
        core.tick()
    assert state_of(core) is State.STOPPED and core.stop_reason == "lost link to the server"


def test_lost_link_is_ignored_with_the_continue_policy() -> None:
    core, _ = make_core(link_grace_s=0.01, link_policy="continue")
    core.server_presence(True)
    start(core)
    core.server_presence(False)
    for _ in range(200):
        core.tick()
    assert state_of(core) is State.RUNNING


def test_invalid_configuration_is_rejected_with_its_reason_and_changes_nothing() -> None:
    core, _ = make_core()
    before = core.params
    core.submit_config(
        ConfigRequest.model_construct(
            request_id="bad",
            params=RegionParams.model_construct(a_h=0.9),
            exercise=None,
            ramp_s=1.0,
            user="",
            v=1,
        )
    )
    far = Exercise.model_construct(**{**Exercise().model_dump(), "center": (0.0, 0.75)})
    core.submit_config(ConfigRequest.model_construct(request_id="far", exercise=far, ramp_s=2.0))
    core.tick()
    acks = [m for m in outbox(core) if isinstance(m, ConfigAck)]
    assert [a.accepted for a in acks] == [False, False]
    assert "a_h" in acks[0].reason and "workspace" in acks[1].reason
    assert core.params == before


def test_configuration_is_applied_at_a_boundary_and_acknowledged() -> None:
    core, _ = make_core()
    core.submit_config(ConfigRequest(request_id="ok", params=RegionParams(a_h=0.05)))
    assert core.params.a_h == 0.03
    core.tick()
    assert core.params.a_h == 0.05
    acks = [m for m in outbox(core) if isinstance(m, ConfigAck)]
    assert acks[0].accepted and acks[0].params["a_h"] == 0.05
    assert radii(core.params).a_h == 0.05


def _largest_step_after_change(ramp_s: float) -> tuple[float, float]:
    core, _ = make_core(quiet=True)
    start(core)
    for _ in range(4000):
        core.tick()
    before = frames(core)
    core.handoff.clear()
    typical = float(np.max(np.abs(np.diff(before["tau"][-1000:], axis=0))))
    core.submit_config(ConfigRequest(request_id="x", params=RegionParams(a_h=0.0), ramp_s=ramp_s))
    for _ in range(3000):
        core.tick()
    after = frames(core)
    step = float(np.max(np.abs(np.diff(after["tau"], axis=0))))
    return step, typical


def test_a_h_change_is_ramped_without_a_torque_jump() -> None:
    ramped, typical = _largest_step_after_change(1.0)
    assert ramped < 3 * typical + 1e-3
    # ramp_s = 0 still fades, as fast as the rig's torque rate allows (no jump: 15 N·m
    # before the fade had a floor).
    sudden, _ = _largest_step_after_change(0.0)
    assert sudden <= RuntimeLimits().torque_rate * 1e-3 + 3 * typical


def test_exercise_cannot_change_during_a_session() -> None:
    core, _ = make_core()
    start(core)
    core.submit_config(ConfigRequest(request_id="ex", exercise=Exercise(kind="line")))
    core.tick()
    acks = [m for m in outbox(core) if isinstance(m, ConfigAck)]
    assert not acks[0].accepted and "during a session" in acks[0].reason


def test_a_session_with_repetitions_completes_by_itself() -> None:
    core, _ = make_core()
    core.submit_config(ConfigRequest(request_id="ex", exercise=Exercise(period=2.0, repetitions=1)))
    core.tick()
    start(core)
    for _ in range(6000):
        core.tick()
    assert state_of(core) is State.IDLE and core.session_id == ""
    ended = [m for m in outbox(core) if isinstance(m, Event) and m.kind == "session_ended"]
    assert ended and ended[0].detail == "completed"


def test_replay_serves_the_ring_and_the_journal(tmp_path: object) -> None:
    from pathlib import Path

    rig = simulated_rig("passive")
    core = ControlCore(
        "rig-j", rig, PARAMS, Exercise(), journal_dir=Path(str(tmp_path)), ring_capacity=10
    )
    core.warm_up()
    rig.enable()
    start(core)
    for _ in range(3000):
        core.tick()
    # What the sender would do: journal every frame of the session.
    for frame, journal in list(core.handoff):
        if journal is not None:
            journal.append(frame)
    first = core.session_first_seq
    assert first is not None
    got = core.replay(first, first + 2999, "s-1")
    seq = np.concatenate([f.samples["seq"] for f in got])
    assert np.array_equal(seq, np.arange(first, first + 3000))


def test_a_session_start_reports_the_rigs_own_limits() -> None:
    """The server explains stops against what the rig enforces, not against defaults."""
    from server.insight.forensics import RigLimits

    core, _ = make_core(force=60.0, watchdog_s=2.0)
    start(core)
    started = [m for m in outbox(core) if isinstance(m, Event) and m.kind == "session_started"]
    assert len(started) == 1
    reported = started[0].snapshot["limits"]
    assert reported["force"] == 60.0 and reported["watchdog_s"] == 2.0
    limits = RigLimits.reported(started[0].snapshot)
    assert (limits.source, limits.force, limits.watchdog_s) == ("rig", 60.0, 2.0)
    assert limits.speed == core.limits.speed


def test_a_configuration_for_another_session_waits_until_the_rig_is_idle() -> None:
    """While a session runs, or a stop is latched, a configuration naming another session is
    refused with the rig's state (it never reaches the present session); a live change of the
    running session (no session named) is still applied."""
    core, _ = make_core()
    start(core, "s-1")
    for _ in range(50):
        core.tick()
    outbox(core)
    core.submit_config(
        ConfigRequest(request_id="other", session_id="s-2", params=RegionParams(a_h=0.05))
    )
    core.submit_config(ConfigRequest(request_id="live", params=RegionParams(a_h=0.035)))
    for _ in range(5):
        core.tick()
    acks = {m.request_id: m for m in outbox(core) if isinstance(m, ConfigAck)}
    assert not acks["other"].accepted and "running with session s-1" in acks["other"].reason
    assert "stop it first" in acks["other"].reason
    assert acks["live"].accepted and core.params.a_h == pytest.approx(0.035)
    core.submit_command(Command(command_id="stop", kind="estop"))
    core.tick()
    assert state_of(core) is State.ESTOP
    outbox(core)
    core.submit_config(
        ConfigRequest(request_id="latched", session_id="s-2", params=RegionParams(a_h=0.05))
    )
    core.tick()
    messages = outbox(core)
    ack = next(m for m in messages if isinstance(m, ConfigAck))
    assert not ack.accepted and "estop" in ack.reason and "reset it first" in ack.reason
    assert core.params.a_h == pytest.approx(0.035)
    assert not [m for m in messages if getattr(m, "kind", "") == "config_applied"]


class LifecycleRig(FaultyRig):
    """A simulated rig with a hardware rig's lifecycle state (``active`` when powered)."""

    lifecycle = "homed"


def test_a_session_starts_only_on_an_active_rig() -> None:
    core, rig = make_core()
    lifecycle_rig = LifecycleRig(rig.inner)
    core.rig = lifecycle_rig
    start(core)
    acks = [m for m in outbox(core) if isinstance(m, CommandAck)]
    assert not acks[-1].accepted and "the rig is homed, not active" in acks[-1].reason
    assert state_of(core) is State.IDLE
    lifecycle_rig.lifecycle = "active"
    start(core)  # the same start on the active rig runs: the path works
    assert state_of(core) is State.RUNNING


def test_an_early_stored_ack_keeps_an_ended_sessions_journal_until_all_of_it_is_in(
    tmp_path: object,
) -> None:
    """The server may acknowledge an ended session (it took the last frames from the ring
    by replay) while frames of it still wait for the sender: the journal is kept until the
    ack covers the session's last sample, and a frame arriving after that is not an error."""
    from pathlib import Path

    rig = simulated_rig("passive")
    core = ControlCore("rig-j", rig, PARAMS, Exercise(), journal_dir=Path(str(tmp_path)))
    core.warm_up()
    rig.enable()
    start(core)
    for _ in range(500):
        core.tick()
    core.submit_command(Command(command_id="t", kind="stop"))
    for _ in range(2000):
        core.tick()
    assert core.session_id == "" and "s-1" in core.journals
    ended = [m for m in outbox(core) if isinstance(m, Event) and m.kind == "session_ended"]
    last = ended[0].snapshot["last_seq"]
    pending = [(f, j) for f, j in core.handoff if j is not None]
    assert pending and pending[-1][0].last_seq == last
    journal = core.journals["s-1"]
    # An ack up to the middle of the session, before any frame was journalled: kept.
    core.stored("s-1", last - 100)
    assert "s-1" in core.journals and journal.path.exists()
    for frame, held in pending:
        assert held.append(frame)
    assert journal.last_seq == last
    core.stored("s-1", last)
    assert "s-1" not in core.journals and not journal.path.exists()
    assert not journal.append(pending[-1][0])  # closed: dropped, never raises
