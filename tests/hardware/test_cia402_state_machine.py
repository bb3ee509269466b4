"""The controller's controlwords (cia402.next_controlword) against the simulated drive's
CiA 402 power state machine: from any state the drive reaches operation enabled within four
SYNCs when power is wanted, leaves it when not, and leaves a fault only by a reset."""

from __future__ import annotations

from collections.abc import Iterator

import can
import canopen
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.hardware import cia402
from controller.hardware.twin.drive import SimDrive
from tests.hardware.conftest import hil_rig

STATES = [
    "SWITCH ON DISABLED",
    "READY TO SWITCH ON",
    "SWITCHED ON",
    "OPERATION ENABLED",
    "QUICK STOP ACTIVE",
    "FAULT",
]


@pytest.fixture(scope="module")
def drive() -> Iterator[SimDrive]:
    bus = can.Bus(interface="virtual", channel="cia402-property")
    yield SimDrive(canopen.Network(bus), hil_rig(), 0)
    bus.shutdown()


def test_statuswords_decode_to_their_states() -> None:
    for name, word in cia402.STATUSWORD.items():
        assert cia402.power_state(word | 0x0210) == name  # remote, voltage bits ignored


@settings(max_examples=200, deadline=None)
@given(start=st.sampled_from(STATES), want=st.booleans(), reset=st.booleans())
def test_controlwords_drive_the_state_machine(
    drive: SimDrive, start: str, want: bool, reset: bool
) -> None:
    drive.state, drive.controlword, drive.mode = start, 0, cia402.MODE_CST
    with drive.lock:
        for _ in range(4):
            state = cia402.power_state(drive.statusword())
            drive.apply_controlword(cia402.next_controlword(state, want, reset))
    final = cia402.power_state(drive.statusword())
    if start == "FAULT" and not reset:
        assert final == "FAULT"  # only the therapist's Reset leaves a fault
    elif want:  # from a fault too, once reset: within four SYNCs
        assert final == "OPERATION ENABLED"
    elif not want:
        assert final != "OPERATION ENABLED"


def test_a_fault_reset_needs_a_rising_edge(drive: SimDrive) -> None:
    drive.state, drive.controlword = "FAULT", cia402.CW_FAULT_RESET
    drive.apply_controlword(cia402.CW_FAULT_RESET)  # held high: no edge
    assert drive.state == "FAULT"
    drive.apply_controlword(cia402.CW_DISABLE_VOLTAGE)
    drive.apply_controlword(cia402.CW_FAULT_RESET)
    assert drive.state == "SWITCH ON DISABLED" and drive.error == 0
