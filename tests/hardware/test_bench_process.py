"""The HIL bench in a process of its own (what ``rehab controller --simulate-hardware``, the
demo's rig-2 and ``rehab bench --hardware`` run): the UDP CAN bus between the processes, a
session through it, a drive's EMCY raised in the other process, and the bench ending with
its parent."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import numpy as np
import pytest

from controller.hardware.rigfile import EXAMPLES, load_rig_file
from controller.hardware.run import HardwareSetup, open_hardware
from controller.hardware.twin.host import BenchError, BenchProcess
from controller.hardware.twin.udpcan import UdpCanBus, pack
from controller.protocol.messages import Command
from tests.hardware.conftest import hil_node, hil_rig
from tests.waiting import wait_for


@pytest.fixture
def pair() -> Iterator[tuple[UdpCanBus, UdpCanBus]]:
    a, b = UdpCanBus("a"), UdpCanBus("b")
    a.connect([b.port])
    b.connect([a.port])
    yield a, b
    a.shutdown()
    b.shutdown()


def test_frames_cross_the_udp_bus_whole(pair: tuple[UdpCanBus, UdpCanBus]) -> None:
    a, b = pair
    sent = [
        can.Message(arbitration_id=0x181, data=[1, 2, 3, 4, 5, 6, 7, 8], is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF, data=[0xFF], is_extended_id=True),
        can.Message(arbitration_id=0x080, data=[], is_extended_id=False),  # a SYNC
        can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
    ]
    before = time.time()
    for msg in sent:
        a.send(msg)
    for msg in sent:
        got = b.recv(timeout=5.0)
        assert got is not None
        assert got.equals(msg, timestamp_delta=None, check_channel=False), (got, msg)
        assert before <= got.timestamp <= time.time()  # the sender's stamp, one clock
    assert b.malformed == 0 and b.refused == 0


def test_a_datagram_that_is_no_frame_is_dropped_and_a_stranger_refused() -> None:
    bus = UdpCanBus("bus")
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        peer.bind(("127.0.0.1", 0))
        bus.connect([peer.getsockname()[1]])
        good = can.Message(arbitration_id=0x281, data=[9, 9], is_extended_id=False)
        target = ("127.0.0.1", bus.port)
        stranger.sendto(pack(good, time.time()), target)  # not a member of the bus
        for junk in (b"", b"\x00" * 3, b"\x01" * 200):
            peer.sendto(junk, target)
        canary = can.Message(arbitration_id=0x181, data=[7], is_extended_id=False)
        peer.sendto(pack(canary, time.time()), target)
        got = bus.recv(timeout=5.0)
        assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == b"\x07"
        assert bus.refused == 1 and bus.malformed == 3
    finally:
        peer.close()
        stranger.close()
        bus.shutdown()


@pytest.fixture
def process_bench() -> Iterator[Callable[..., HardwareSetup]]:
    opened: list[HardwareSetup] = []

    def make(**options: Any) -> HardwareSetup:
        # The drives' heartbeat consumers are real here: a stall of this loaded test process
        # longer than the file's 500 ms would fault the rig (tests/hardware/
        # test_bench_devices.py tests that reaction; these tests test the rest).
        patient = hil_rig(("consumer_ms = 500", "consumer_ms = 5000"))
        setup = open_hardware(patient, simulate=True, process=True, **options)
        opened.append(setup)
        return setup

    yield make
    for setup in opened:
        setup.close()


def test_a_session_runs_on_drives_in_another_process_and_their_emcy_stops_it(
    process_bench: Callable[..., HardwareSetup],
) -> None:
    setup = process_bench(patient="passive")
    host = setup.bench_process
    assert host is not None and setup.bench is None
    assert host.process.pid != 0 and host.process.poll() is None
    with hil_node(setup) as node:
        node.core.submit_command(Command(command_id="s", kind="start", session_id="p"))
        wait_for(lambda: node.core.running)
        first = node.core.seq
        start_hand = host.hand()
        wait_for(lambda: node.core.seq - first > 2000)
        assert node.core.running, node.core.stop_reason  # canary: the session runs
        counters = host.call("counters")
        assert counters["steps"] > 2000 and counters["malformed"] == 0
        assert np.linalg.norm(host.hand() - start_hand) > 1e-3  # the plant moved on SYNC
        assert host.call("drive_states") == ["OPERATION ENABLED"] * 2
        host.call("drive_fault", 0, 0x2310)  # the shoulder drive, in the bench's process
        wait_for(lambda: not node.core.running)
        assert setup.driver.fault_code == 0x2310
        assert "drive 1 (shoulder): EMCY 0x2310 continuous over-current" in node.core.stop_reason
    with pytest.raises(BenchError, match="no bench handle 'nothing'"):
        host.call("nothing")


def test_a_bench_that_cannot_start_says_why() -> None:
    xy = load_rig_file(EXAMPLES / "xy-gantry.toml")
    with pytest.raises(BenchError, match="did not start: PatientError: unknown patient model"):
        BenchProcess(xy, patient="nobody")


def test_the_bench_process_ends_with_its_parent(
    process_bench: Callable[..., HardwareSetup],
) -> None:
    """The parent gone (its end of the child's stdin closes, as when it is killed): the
    bench's process ends by itself, its devices closed."""
    setup = process_bench()
    host = setup.bench_process
    assert host is not None and host.process.stdin is not None
    assert host.speed() >= 0.0  # canary: the child answers
    host.process.stdin.close()
    assert host.process.wait(timeout=30.0) == 0
