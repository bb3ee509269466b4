"""Every stop is smooth and final (issue 7, item 2): a stop fades into the stop law over
20–50 ms, the hand stays slow while the person keeps pushing (escalated damping, or torque
off when even that cannot hold it), and the emergency stop is IEC 60204-1 category 1."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest

from controller.protocol import Command, Event, Exercise
from controller.runtime.core import ControlCore, RuntimeLimits, State
from controller.runtime.exercise import build_trajectory
from controller.sim import patients as pt
from controller.sim.plant import PlantParams, hand_velocity
from controller.sim.scenarios import TRUE_ARM
from controller.sim.trajectories import TrajectorySample
from tests.runtime.test_bumpless import PARAMS, LoggingRig

DIAGONAL = np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])


@dataclass(frozen=True)
class SpikeThenPush(pt.PatientModel):
    """The audit's patient: a 150 N half-sine spike of 0.2 s at 45° from ``spike_t``, then a
    140 N push along −x held from ``hold_t`` (50 ms quintic onset). ``hill`` is the Hill
    ``v_max`` (m/s; ``inf``: the force does not fall with hand speed, as in the audit)."""

    name: ClassVar[str] = "spike-then-push"
    spike_t: float = 4.0
    hold_t: float = math.inf
    hill: float = math.inf

    def _drive(
        self, t: np.ndarray, desired: TrajectorySample, rng: np.random.Generator
    ) -> pt.PatientDrive:
        s = np.clip((t - self.spike_t) / 0.2, 0.0, 1.0)
        spike = np.where((t >= self.spike_t) & (t <= self.spike_t + 0.2), np.sin(np.pi * s), 0.0)
        h = np.clip((t - self.hold_t) / 0.05, 0.0, 1.0) if math.isfinite(self.hold_t) else 0 * t
        hold = 140.0 * h**3 * (10.0 - 15.0 * h + 6.0 * h * h)
        n = len(t)
        return pt.PatientDrive(
            x_int=desired.x.copy(),
            xd_int=desired.xd.copy(),
            k_int=np.zeros(n),
            d_int=np.zeros(n),
            f_ext=150.0 * spike[:, None] * DIAGONAL + hold[:, None] * np.array([-1.0, 0.0]),
            hill_speed=self.hill,
        )


@dataclass
class StopRun:
    stop_tick: int
    reason: str
    step_into_stop: float  # N·m, largest per-tick step from the last running tick, 100 ms on
    step_in_stop: float  # N·m, largest per-tick step after that, until torque off if any
    speed_after: float  # m/s, largest hand speed after the stop, until torque off if any
    speed_hold: float  # m/s, largest hand speed once the push is held (whole run)
    torque_off_tick: int | None
    final_state: str


def run_stop(
    patient: pt.PatientModel, seconds: float = 8.0, dt: float = 1e-3, **limits: Any
) -> tuple[StopRun, ControlCore, LoggingRig]:
    """A running session on the (noise-free) simulated rig until ``seconds``."""
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    exercise = Exercise()
    rig = LoggingRig(plant, patient, build_trajectory(exercise), dt=dt)
    core = ControlCore("rig-s", rig, PARAMS, exercise, dt=dt, limits=RuntimeLimits(**limits))
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    speeds: list[float] = []
    stop = off = None
    for i in range(round(seconds / dt)):
        core.tick()
        speeds.append(math.hypot(*hand_velocity(rig._packed, *rig._y)))
        if stop is None and core.state is not State.RUNNING:
            stop = i
        if off is None and not rig.enabled:
            off = i
    assert stop is not None, "the session never stopped"
    tau = np.array(rig.log)
    steps = np.max(np.abs(np.diff(tau, axis=0)), axis=1)  # steps[i]: from write i to i + 1
    end = off if off is not None else len(tau)
    window = round(0.1 / dt)
    hold_t = getattr(patient, "hold_t", math.inf)
    hold = round(hold_t / dt) if math.isfinite(hold_t) else len(speeds)
    return (
        StopRun(
            stop_tick=stop,
            reason=core.stop_reason,
            step_into_stop=float(steps[stop - 1 : stop - 1 + window].max()),
            step_in_stop=float(steps[stop - 1 + window : end - 1].max(initial=0.0)),
            speed_after=max(speeds[stop:end]),
            speed_hold=max(speeds[hold:], default=0.0),
            torque_off_tick=off,
            final_state=core.state.value + (" / torque off" if off is not None else ""),
        ),
        core,
        rig,
    )


def test_the_speed_limit_stop_fades_in_and_shrinks_with_the_time_step() -> None:
    """The audit's 45° spike with the force limit out of the way, so that the 2 m/s limit
    trips while the hand is in R-DR (before: a 16 N·m step that did not shrink with dt)."""
    run, _, _ = run_stop(SpikeThenPush(), seconds=4.6, force=1e6)
    fine, _, _ = run_stop(SpikeThenPush(), seconds=4.6, dt=5e-4, force=1e6)
    print(
        f"speed-limit stop: into the stop {run.step_into_stop:.3f} N·m/tick at 1 kHz, "
        f"{fine.step_into_stop:.3f} at 2 kHz; in the stop {run.step_in_stop:.3f}; "
        f"largest speed after it {run.speed_after:.2f} m/s ({run.final_state})"
    )
    assert run.reason == fine.reason == "speed limit"
    assert run.step_into_stop < 2.0
    assert fine.step_into_stop < 0.7 * run.step_into_stop  # continuous: shrinks with dt


@pytest.mark.parametrize("hill", [math.inf, 2.5], ids=["no-hill", "hill"])
def test_the_force_limit_stop_fades_in_and_holds_the_hand(hill: float) -> None:
    run, _, _ = run_stop(SpikeThenPush(hill=hill), seconds=5.0)
    print(
        f"force-limit stop (Hill v_max {hill}): into the stop {run.step_into_stop:.3f} N·m/tick, "
        f"in the stop {run.step_in_stop:.3f}; largest speed after it {run.speed_after:.2f} m/s"
    )
    assert run.reason == "force limit"
    assert run.step_into_stop < 2.5 and run.step_in_stop < 3.5
    assert run.torque_off_tick is None
    if math.isfinite(hill):
        assert run.speed_after < 1.0


@pytest.mark.parametrize("hill", [math.inf, 2.5], ids=["no-hill", "hill"])
def test_a_push_held_against_the_stopped_rig(hill: float) -> None:
    """140 N held after the stop. With a Hill-type patient the escalated damping and the
    saturated actuators keep the hand slow; without (a force that does not fall with speed,
    more than the actuators can resist) the hand passes the speed limit and the rig faults
    to torque off instead of accelerating with it."""
    run, core, rig = run_stop(SpikeThenPush(hold_t=5.0, hill=hill), seconds=7.0)
    print(
        f"held 140 N (Hill v_max {hill}): in the stop {run.step_in_stop:.3f} N·m/tick; largest "
        f"speed after the stop {run.speed_after:.2f} m/s, during the push {run.speed_hold:.2f} "
        f"m/s; {run.final_state}"
    )
    if math.isfinite(hill):
        assert run.torque_off_tick is None and run.speed_hold < 1.0
        assert core._damping > 0.0  # the damping was escalated
    else:
        assert run.torque_off_tick is not None and not rig.enabled
        assert "in the stop" in core.fault_detail or "in the stop" in str(
            [m.detail for m in _events(core)]
        )
        tau = np.array(rig.log)
        assert np.all(tau[run.torque_off_tick + 1 :] == 0.0)


def _powered(rig: LoggingRig) -> bool:
    return bool(rig.enabled)  # read afresh: mypy would narrow it across ticks


def _state(core: ControlCore) -> State:
    return core.state


def _events(core: ControlCore) -> list[Event]:
    out = []
    while not core.outbox.empty():
        m = core.outbox.get()
        if isinstance(m, Event):
            out.append(m)
    return out


def _running(plant: PlantParams, ticks: int) -> tuple[ControlCore, LoggingRig]:
    """A core on a passive patient's rig, ``ticks`` into a session on the default exercise."""
    exercise = Exercise()
    rig = LoggingRig(plant, pt.Passive(), build_trajectory(exercise))
    core = ControlCore("rig-e", rig, PARAMS, exercise)
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    for _ in range(ticks):
        core.tick()
    return core, rig


def test_the_emergency_stop_brakes_then_removes_power() -> None:
    """Category 1: damping from the very next tick, then motor power off once the hand is
    at rest (or after ``estop_brake_s``); a reset powers the rig again."""
    core, rig = _running(PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0), 3000)
    core.submit_command(Command(command_id="e", kind="estop"))
    core.tick()
    assert core.state is State.ESTOP and _powered(rig)
    ticks = 0
    while _powered(rig) and ticks < 1000:
        core.tick()
        ticks += 1
    assert not _powered(rig) and core.torque_off
    assert ticks * core.dt <= core.limits.estop_brake_s + 0.002
    details = [e.detail for e in _events(core) if e.kind == "emergency_stop"]
    assert details[0].startswith("emergency stop") and "motor power removed" in details[-1]
    core.submit_command(Command(command_id="r", kind="reset"))
    core.tick()
    assert _state(core) is State.IDLE and _powered(rig) and not core.torque_off


def test_a_stop_fades_over_20_to_50_ms_from_the_applied_torque() -> None:
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    exercise = Exercise()
    rig = LoggingRig(plant, pt.Passive(), build_trajectory(exercise))
    core = ControlCore("rig-f", rig, PARAMS.replace(a_h=0.0), exercise)
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    for _ in range(3000):
        core.tick()
    before = rig.log[-1].copy()
    core.fault("test fault")
    core.tick()
    assert _state(core) is State.STOPPED and core.fault_detail == "test fault"
    assert np.allclose(rig.log[-1], before)  # the first stopped tick: the torque of the last
    blend = core._blend
    assert blend is not None
    lo, hi = core.limits.stop_blend_s
    assert round(lo / core.dt) <= blend.ticks <= round(hi / core.dt)
    for _ in range(blend.ticks + 1):
        core.tick()
    assert core._blend is None and rig.enabled


def test_the_distance_recorded_in_an_emergency_stop_is_to_the_last_desired_point() -> None:
    """An emergency stop during a session keeps the session's last desired point as the
    reference of the recorded distance: the hand off the path is not recorded as 0 cm."""
    from controller.law.fast2dof import OUT_R

    core, _ = _running(PlantParams(arm=TRUE_ARM), 1500)
    desired = core._inp[6:8].copy()
    core.submit_command(Command(command_id="e", kind="estop"))
    for _ in range(20):
        core.tick()
    assert _state(core) is State.ESTOP
    np.testing.assert_allclose(core._inp[6:8], desired)
    hand = core.arm.fk(core._last_reading.q)  # type: ignore[union-attr]
    assert core._out[OUT_R] == pytest.approx(float(np.hypot(*(hand - desired))), abs=1e-9)
