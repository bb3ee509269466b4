"""The runtime on an XY gantry (issue 21): a session on the simulated gantry follows the
path as closely as the simulator's general law does, the emergency stop is a smooth
category-1 stop, a stop's damping and the record see the gantry's own kinematics, the
status names the rig's kinematics and reach, and an exercise is checked against the
gantry's rectangle."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from controller.arm.xy import XYGantry
from controller.protocol import Command, ConfigAck, ConfigRequest, Exercise
from controller.runtime.core import ControlCore, State
from controller.runtime.exercise import build_trajectory
from controller.runtime.link import Sender
from controller.runtime.node import (
    RigNode,
    default_law,
    default_limits,
    simulated_rig,
    simulated_xy_rig,
)
from controller.runtime.rig import SimulatedXYRig
from controller.sim import patients as pt
from controller.sim.gantry import (
    GANTRY_WORKSPACE,
    NOMINAL_GANTRY,
    GantryPlant,
    gantry_metrics,
    run_gantry_scenario,
)
from tests.runtime.test_bumpless import LoggingRig
from tests.runtime.test_stops import Push

QUIET = GantryPlant(force_noise=0.0, velocity_noise=0.0)


class LoggingXYRig(LoggingRig, SimulatedXYRig):
    """The simulated gantry, remembering every force it was given (N)."""

    def speed(self) -> float:
        """True hand speed, m/s (the axes are in metres)."""
        return float(math.hypot(self._y[2], self._y[3]))


def _core(rig: SimulatedXYRig, **law: Any) -> ControlCore:
    core = ControlCore(
        "rig-xy", rig, default_law(rig).replace(**law), Exercise(), limits=default_limits(rig)
    )
    core.warm_up()
    rig.enable()
    return core


def test_a_session_on_the_simulated_gantry_tracks_the_path_as_the_simulator_does() -> None:
    """``rehab sim --kinematics xy --scenario paper-i`` (compensated plant: the rig's
    friction fed forward) against the runtime's compiled law on the same gantry, patient
    and circle: the same tracking error, to a quarter."""
    seconds = 10.0
    sim = gantry_metrics(run_gantry_scenario("assistive", duration=seconds))
    rig = simulated_xy_rig("passive")
    core = _core(rig, a_h=0.0)  # paper-i: robot-dominant
    core.submit_command(Command(command_id="s", kind="start", session_id="xy-1"))
    errors = []
    for _ in range(round(seconds / core.dt)):
        core.tick()
        assert core.running, core.stop_reason
        errors.append(float(np.linalg.norm(rig.hand() - core._inp[6:8])))
        core.handoff.clear()
    rms = math.sqrt(float(np.mean(np.square(errors))))
    print(f"gantry runtime RMS {rms * 100:.2f} cm, simulator {sim['rms_error_m'] * 100:.2f} cm")
    assert rms <= 1.25 * sim["rms_error_m"]
    assert max(errors) <= 1.25 * sim["max_error_m"]
    box = NOMINAL_GANTRY.plausible_set()
    assert np.all(core.theta >= box.low) and np.all(core.theta <= box.high)


def test_the_idle_record_and_the_stop_damping_use_the_gantrys_kinematics() -> None:
    """Idle: the recorded hand is ``S q + x0`` of the carriages (not a 2-link arm's), the
    force the gantry's damping ``−K_s q̇`` (N)."""
    rig = LoggingXYRig(
        QUIET, pt.Passive(), build_trajectory(Exercise()), workspace=GANTRY_WORKSPACE
    )
    core = _core(rig)
    for _ in range(50):
        core.tick()
    reading = rig.read()
    latest = core.builder.latest()
    assert latest is not None
    sample = latest[0]
    gantry = XYGantry(NOMINAL_GANTRY)
    np.testing.assert_allclose(sample["x"], gantry.fk(reading.q), atol=1e-6)
    np.testing.assert_allclose(sample["x"], rig.hand(), atol=1e-6)
    rig._state[2:4] = (0.004, -0.002)  # the carriages moving, m/s (a force within a tick's slope)
    core.tick()
    k_s = np.asarray(core.params.K_s)
    np.testing.assert_allclose(rig.log[-1], -k_s * (0.004, -0.002), atol=1e-9)


def _estop_run(patient: pt.PatientModel, press: float = 3.0) -> dict[str, float]:
    rig = LoggingXYRig(QUIET, patient, build_trajectory(Exercise()), workspace=GANTRY_WORKSPACE)
    core = _core(rig)
    core.submit_command(Command(command_id="s", kind="start", session_id="xy-e"))
    pressed = round(press / core.dt)
    speeds: list[float] = []
    release = off = None
    for i in range(pressed + round(2.0 / core.dt)):
        if i == pressed:
            core.submit_command(Command(command_id="e", kind="estop"))
        core.tick()
        if i < pressed:
            assert core.running, core.stop_reason
        speeds.append(rig.speed())
        if release is None and core.brake.release is not None:
            release = i
        if off is None and not rig.enabled:
            off = i
            break
    assert release is not None and off is not None, "power was never removed"
    assert core.state is State.ESTOP and core.torque_off
    tau = np.array(rig.log)
    steps = np.max(np.abs(np.diff(tau, axis=0)), axis=1)
    return {
        "step": float(steps[pressed - 1 :].max()),
        "speed_held": max(speeds[pressed:release]),
        "release_s": (release - pressed) * core.dt,
        "speed_at_off": speeds[off],
        "force_before_off": float(np.abs(tau[off - 1]).max()),
        "force_before_press": float(np.abs(tau[pressed - 1]).max()),
    }


@pytest.mark.parametrize(
    "patient",
    [pt.Passive(), Push(force=60.0, ease_at=3.3)],
    ids=["passive", "60N-push"],
)
def test_the_gantry_emergency_stop_is_a_smooth_category_1_stop(patient: pt.PatientModel) -> None:
    """As on the 2-link rig (tests/runtime/test_stops.py): from the press to power off the
    force changes by at most the torque slope a tick (2 N at 1 kHz), the push is cancelled
    while the stop brakes and holds, and power goes at rest with no force applied."""
    run = _estop_run(patient)
    print(f"gantry e-stop, {patient.name}: {run}")
    assert run["step"] <= 2.0 + 1e-9  # N per tick
    assert run["speed_held"] <= 0.5
    assert run["speed_at_off"] < 0.02
    assert run["force_before_off"] <= 1.5
    assert run["release_s"] < 1.0


def test_the_status_names_the_kinematics_and_the_reach() -> None:
    """A gantry's status: ``kinematics = "xy"`` and its rectangle, no links; a 2-link rig's
    keeps its links and the default kinematics."""
    xy = RigNode("rig-3", simulated_xy_rig())
    status = Sender(xy.core, None, xy.loop).status()  # type: ignore[arg-type]
    assert status.kinematics == "xy" and status.workspace == GANTRY_WORKSPACE
    assert status.arm is None
    two = RigNode("rig-1", simulated_rig())
    status = Sender(two.core, None, two.loop).status()  # type: ignore[arg-type]
    assert status.kinematics == "two-link" and status.workspace is None
    assert status.arm == (two.rig.arm.l1, two.rig.arm.l2)  # type: ignore[union-attr]


def _ack(core: ControlCore) -> ConfigAck:
    while True:
        message = core.outbox.get_nowait()
        if isinstance(message, ConfigAck):
            return message


def test_an_exercise_is_checked_against_the_gantrys_rectangle() -> None:
    """2 cm inside ``[-0.25, 0.25] × [0.25, 0.65]`` m: a circle of 10 cm about (0.12, 0.45)
    reaches x = 0.22 (accepted), about (0.14, 0.45) x = 0.24 (refused, naming the reach); a
    path a 2-link arm could not reach but the gantry can (its corner) is accepted."""
    rig = simulated_xy_rig()
    core = _core(rig)
    for centre, accepted in (((0.12, 0.45), True), ((0.14, 0.45), False), ((-0.1, 0.33), True)):
        ex = Exercise(center=centre, size=(0.1, 0.1) if centre[1] > 0.4 else (0.05, 0.05))
        core.submit_config(ConfigRequest(request_id=f"c{centre}", exercise=ex))
        core.tick()
        ack = _ack(core)
        assert ack.accepted is accepted, ack.reason
        if not accepted:
            assert "gantry's reach" in ack.reason and "leaves the workspace" in ack.reason
