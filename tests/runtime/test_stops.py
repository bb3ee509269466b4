"""Every stop is smooth and final (issue 7, item 2): a stop fades into the stop law over
20–50 ms, the hand stays slow while the person keeps pushing (escalated damping, or torque
off when even that cannot hold it), and the emergency stop is IEC 60204-1 category 1."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest

from controller.paths.trajectories import TrajectorySample
from controller.protocol import Command, Event, Exercise
from controller.runtime.core import ControlCore, State
from controller.runtime.exercise import build_trajectory
from controller.runtime.limits import RuntimeLimits
from controller.sim import patients as pt
from controller.sim.plant import PlantParams, hand_velocity
from controller.sim.scenarios import TRUE_ARM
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
        assert core.brake.damping > 0.0  # the damping was escalated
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
    """Category 1: braking from the very next tick, then the torque faded to zero and motor
    power off once the hand is at rest (or after ``estop_brake_s``); a reset powers the rig
    again."""
    core, rig = _running(PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0), 3000)
    core.submit_command(Command(command_id="e", kind="estop"))
    core.tick()
    assert core.state is State.ESTOP and _powered(rig)
    ticks = 0
    while _powered(rig) and ticks < 1000:
        core.tick()
        ticks += 1
    assert not _powered(rig) and core.torque_off
    release = core.brake.release
    assert release is not None  # power went off at the end of the release, not before
    assert ticks * core.dt <= core.limits.estop_brake_s + release.ticks * core.dt + 0.002
    assert np.abs(rig.log[-2]).max() <= core.limits.torque_step  # faded before power off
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


@dataclass(frozen=True)
class Push(pt.PatientModel):
    """A person pushing ``force`` N along ``direction`` from ``onset`` (quintic rise over
    ``rise`` s), easing off from ``ease_at`` over ``ease`` s (``inf``: held), Hill ``v_max``
    ``hill`` m/s (issue 19's audit: 60 N against the law, 150 N)."""

    name: ClassVar[str] = "push"
    force: float = 60.0
    onset: float = 2.0
    rise: float = 0.1
    ease_at: float = math.inf
    ease: float = 0.2
    hill: float = 2.5
    direction: tuple[float, float] = (-1.0, 0.0)

    def _drive(
        self, t: np.ndarray, desired: TrajectorySample, rng: np.random.Generator
    ) -> pt.PatientDrive:
        def smooth(u: np.ndarray) -> np.ndarray:
            u = np.clip(u, 0.0, 1.0)
            out: np.ndarray = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
            return out

        f = self.force * smooth((t - self.onset) / self.rise)
        if math.isfinite(self.ease_at):
            f = f * (1.0 - smooth((t - self.ease_at) / self.ease))
        n = len(t)
        return pt.PatientDrive(
            x_int=desired.x.copy(),
            xd_int=desired.xd.copy(),
            k_int=np.zeros(n),
            d_int=np.zeros(n),
            f_ext=f[:, None] * np.array(self.direction),
            hill_speed=self.hill,
        )


@dataclass
class EstopRun:
    step: float  # N·m, largest per-tick torque change from the press to power off
    speed_held: float  # m/s, largest hand speed from the press until the release begins
    release_s: float  # s from the press to the start of the release
    off_s: float  # s from the press to power off
    speed_at_off: float  # m/s
    torque_before_off: float  # N·m, the last torque written before power off
    before_step: float  # N·m, largest per-tick change in the 0.5 s before the press


def run_estop(patient: pt.PatientModel, dt: float = 1e-3, press: float = 3.0) -> EstopRun:
    """A session on the noise-free simulated rig, the emergency stop pressed at ``press``."""
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    exercise = Exercise()
    rig = LoggingRig(plant, patient, build_trajectory(exercise), dt=dt)
    core = ControlCore("rig-e", rig, PARAMS, exercise, dt=dt)
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    pressed = round(press / dt)
    speeds: list[float] = []
    release = off = None
    for i in range(pressed + round(2.0 / dt)):
        if i == pressed:
            core.submit_command(Command(command_id="e", kind="estop"))
        core.tick()
        speeds.append(math.hypot(*hand_velocity(rig._packed, *rig._y)))
        if release is None and core.brake.release is not None:
            release = i
        if off is None and not rig.enabled:
            off = i
            break
    assert release is not None and off is not None, "power was never removed"
    tau = np.array(rig.log)
    steps = np.max(np.abs(np.diff(tau, axis=0)), axis=1)
    return EstopRun(
        step=float(steps[pressed - 1 :].max()),
        speed_held=max(speeds[pressed:release]),
        release_s=(release - pressed) * dt,
        off_s=(off - pressed) * dt,
        speed_at_off=speeds[off],
        torque_before_off=float(np.abs(tau[off - 1]).max()),
        before_step=float(steps[pressed - round(0.5 / dt) : pressed - 1].max()),
    )


@pytest.mark.parametrize(
    "patient",
    [
        Push(force=60.0, ease_at=3.3),
        Push(force=150.0, onset=2.95, rise=0.05, ease_at=3.2, ease=0.1),
    ],
    ids=["60N", "150N"],
)
def test_the_emergency_stop_is_a_controlled_stop_under_a_push(patient: Push) -> None:
    """Issue 19, item 1: before, the press stepped the torque by 20 N·m (29.5 N·m here) on
    the next tick, stopped cancelling the push so the hand ran to 1.3 m/s, and removed power
    at 0.5 s with the hand still moving. Now the torque fades in, the push is cancelled while
    the stop brakes and holds, and once the push eases and the hand rests the torque fades
    to zero before power goes."""
    run = run_estop(patient)
    print(f"e-stop under a {patient.force:g} N push: {run}")
    assert run.step <= 2.0  # N·m per tick at 1 kHz, the press and the power-off included
    assert run.speed_held <= 0.5
    assert run.speed_at_off < 0.02  # power removed at rest
    assert run.torque_before_off <= 1.5  # ... with no torque applied
    assert run.release_s < 1.0  # at rest, not at the time limit


def test_a_push_held_through_the_emergency_stop_is_released_gently_at_its_time_limit() -> None:
    """A person who keeps pushing 60 N: the stop holds the hand still for ``estop_brake_s``
    (the push cancelled), then fades its torque to zero over ``estop_release_s`` and removes
    power with none applied, so the hand yields to the push instead of being let go at once
    (the patient's own force, Hill-limited, moves it from then on)."""
    run = run_estop(Push(force=60.0))
    limits = RuntimeLimits()
    print(f"e-stop with a held 60 N push: {run}")
    assert run.step <= 2.0 and run.speed_held <= 0.5
    assert run.release_s == pytest.approx(limits.estop_brake_s, abs=2e-3)
    assert run.off_s >= limits.estop_brake_s + limits.estop_release_s - 2e-3
    assert run.torque_before_off <= 1.5
