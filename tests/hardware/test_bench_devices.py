"""The controller against the HIL bench's simulated devices, through canopen and RDT:
configuration, the lifecycle, homing, EMCY, a silent controller, a stale force sensor."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.cli import main
from controller.hardware import cia402
from controller.hardware.driver import NotReady
from controller.hardware.run import HardwareSetup
from controller.hardware.twin.bench import HEARTBEAT_ERROR
from controller.protocol.messages import Command
from controller.runtime.core import State
from tests.hardware.conftest import HIL, hil_node, hil_rig
from tests.waiting import wait_for

Bench = Callable[..., HardwareSetup]


def state_of(node: Any) -> Callable[[], str]:
    return lambda: f"({node.core.state.value}: {node.core.stop_reason})"


def ticker(rig: Any) -> Callable[[tuple[float, float]], Any]:
    """One tick by hand: read the rig, write ``tau`` (N·m), wait a period; the reading."""

    def tick(tau: tuple[float, float]) -> Any:
        reading = rig.read()
        rig.write(np.array(tau))
        time.sleep(0.001)
        return reading

    return tick


def test_drives_are_configured_over_sdo_and_mapped(bench: Bench) -> None:
    setup = bench()
    rig = setup.rig_file
    assert setup.driver.state.value == "homed"
    assert setup.driver.transitions == [("unconfigured", "configured"), ("configured", "homed")]
    assert setup.bench is not None
    for drive in setup.bench.drives:
        i = drive.i
        store = drive.node.data_store
        for write in cia402.configuration(rig, i):
            stored = drive.node.object_dictionary.get_variable(write.index, write.subindex)
            assert stored is not None
            assert stored.decode_raw(store[write.index][write.subindex]) == write.value, write
        assert drive.node.nmt.state == "OPERATIONAL"
        assert drive.mapped and drive.consumer == (127, 0.5)
        # the mapping the controller wrote through canopen's PDO maps, read back by the drive
        assert [v.index for v in drive.node.tpdo[2].map] == [0x6041, 0x6061, 0x6077, 0x603F]
        assert drive.node.tpdo[1].trans_type == 1 and drive.node.rpdo[1].trans_type == 1


def test_lifecycle_power_torque_emcy_and_reset(bench: Bench) -> None:
    setup = bench()
    assert setup.bench is not None
    rig, driver, twin = setup.rig, setup.driver, setup.bench

    tick = ticker(rig)

    rig.enable()
    wait_for(lambda: tick((0.0, 0.0)) and all(d.state == "OPERATION ENABLED" for d in twin.drives))
    for _ in range(20):
        tick((1.01, -0.5))
    lsb = [a.torque_lsb for a in setup.rig_file.axes]
    wait_for(lambda: tick((1.01, -0.5)) is not None and twin.tau[0] != 0.0)
    assert twin.tau[0] == pytest.approx(1.01, abs=lsb[0] / 2)
    assert twin.tau[1] == pytest.approx(-0.5, abs=lsb[1] / 2)
    twin.drives[1].fault(0x2310)
    with pytest.raises(RuntimeError, match=r"drive 2 \(elbow\).*0x2310 continuous over-current"):
        wait_for(lambda: tick((0.0, 0.0)) is None)
    assert driver.state.value == "error" and driver.fault_code == 0x2310
    rig.disable()
    tick((0.0, 0.0))  # latched: no second report, readings flow
    rig.enable()  # the therapist's Reset: a fault reset edge, then the power-on sequence
    wait_for(lambda: tick((0.0, 0.0)) is not None and twin.drives[1].state == "OPERATION ENABLED")
    assert driver.state.value == "active" and driver.fault == ""
    assert [t for _, t in driver.transitions] == [
        "configured",
        "homed",
        "active",
        "error",
        "active",
    ]


def test_unhomed_rig_refuses_to_start_until_homed(
    bench: Bench, capsys: Any, tmp_path: Path
) -> None:
    cia = hil_rig(('method = "absolute"', 'method = "cia402"'))
    with pytest.raises(NotReady, match=r"rig rig-2 is not homed: drive 1 \(shoulder"):
        bench(cia)
    path = tmp_path / "hil-cia402.toml"  # the command says so too, in words, exit 2
    path.write_text(HIL.read_text().replace('method = "absolute"', 'method = "cia402"'))
    assert main(["controller", "--hardware", str(path), "--simulate-hardware"]) == 2
    assert "is not homed" in capsys.readouterr().err
    setup = bench(cia, home=True)  # the drives' homing: their encoders find the reference
    assert setup.driver.state.value == "homed"
    assert setup.bench is not None
    for drive, twin in zip(setup.driver.bus.drives, setup.bench.drives, strict=True):
        q = drive.position_sdo() / drive.axis.counts_per_joint_unit
        assert q == pytest.approx(twin.q, abs=1e-5)  # homed: the true joint position


def test_a_wrong_absolute_offset_refuses_to_start(bench: Bench) -> None:
    bad = hil_rig(("offset = 0                   # counts at q = 0", "offset = 3000000 #"))
    with pytest.raises(NotReady, match=r"not calibrated: drive 1 \(shoulder.*outside its limits"):
        bench(bad, physical=hil_rig())  # the drives' true offset is 0


def test_a_frozen_controller_is_stopped_by_the_drives_heartbeat_consumers(bench: Bench) -> None:
    setup = bench(patient="intent")
    assert setup.bench is not None
    twin = setup.bench
    node = hil_node(setup)
    release = threading.Event()
    with node:
        node.core.submit_command(Command(command_id="c1", kind="start", session_id="s-frozen"))
        wait_for(lambda: node.core.running and node.core.ticks > 500, why=state_of(node))
        assert all(d.state == "OPERATION ENABLED" for d in twin.drives)  # canary: powered
        beats = twin.beats
        wait_for(lambda: twin.beats > beats + 3)  # the loop's heartbeat reaches the drives
        frozen_tick = node.core.tick

        def frozen() -> None:  # the loop thread hangs inside its tick
            release.wait()

        node.core.tick = frozen  # type: ignore[method-assign]
        wait_for(lambda: all(d.faults for d in twin.drives), timeout=30.0)
        watchdog_trips = node.loop.watchdog.trips  # the software watchdog (2 s) comes later
        last_beat = twin.last_beat
        assert last_beat is not None
        for drive in twin.drives:
            at, code = drive.faults[-1]
            assert code == HEARTBEAT_ERROR
            assert at - last_beat >= 0.5  # the consumer time, not earlier
        assert watchdog_trips == 0
        # the drives' own fault reaction brakes the arm to rest and removes power
        wait_for(lambda: all(d.state == "FAULT" for d in twin.drives), timeout=30.0)
        assert twin.free_steps > 0 and twin.speed() < 0.05
        node.core.tick = frozen_tick  # type: ignore[method-assign]
        release.set()


def test_a_stale_force_sensor_faults_the_rig(bench: Bench) -> None:
    setup = bench()
    assert setup.bench is not None
    node = hil_node(setup)
    with node:
        node.core.submit_command(Command(command_id="c1", kind="start", session_id="s-stale"))
        wait_for(lambda: node.core.running and node.core.ticks > 300, why=state_of(node))
        records = setup.driver.sensor.records
        wait_for(lambda: setup.driver.sensor.records > records + 50)  # canary: streaming
        assert node.core.state is State.RUNNING
        setup.bench.sensor.frozen = True
        wait_for(lambda: node.core.state is State.STOPPED)
        assert "force sensor: force reading 201 ticks old" in node.core.stop_reason
        assert "torque off" in node.core.stop_reason
        assert setup.driver.state.value == "error"


@pytest.mark.parametrize("category", [1, 0])
def test_power_off_goes_through_the_drives_quick_stop(bench: Bench, category: int) -> None:
    """The runtime's torque off (a failed read, the watchdog, a hand too fast) on a moving
    arm: with stop category 1 the drives get *quick stop* and brake the arm by themselves
    (their own reaction, 0x605A) before power goes; with category 0 power goes at once and
    the arm coasts (the drives apply no torque)."""
    setup = bench(hil_rig(("stop_category = 1", f"stop_category = {category}")))
    assert setup.bench is not None
    rig, twin = setup.rig, setup.bench

    tick = ticker(rig)

    rig.enable()
    wait_for(lambda: tick((0.0, 0.0)) and all(d.state == "OPERATION ENABLED" for d in twin.drives))
    wait_for(lambda: tick((3.0, 0.0)) is not None and twin.speed() > 0.8)  # swing the arm
    swing = twin.speed()
    rig.disable()
    seen: set[str] = set()
    braking: list[float] = []

    def stopped() -> bool:
        tick((0.0, 0.0))
        seen.update(d.state for d in twin.drives)
        braking.append(float(twin.tau[0] * twin._reading.qd[0]))  # torque · speed, W
        return all(d.state == "SWITCH ON DISABLED" for d in twin.drives)

    wait_for(stopped)
    if category == 1:
        assert "QUICK STOP ACTIVE" in seen
        assert min(braking) < -0.1  # the drive's torque opposed the motion: it braked
        # each drive ends its reaction when its own joint is at rest (< 0.02 rad/s); the
        # other joint's motion may stir it again a little
        assert twin.speed() < 0.3 * swing, (twin.speed(), swing)
    else:
        assert "QUICK STOP ACTIVE" not in seen
        assert all(p == 0.0 for p in braking[1:])  # no torque after power off: it coasts
        assert twin.speed() > 0.6 * swing, (twin.speed(), swing)
