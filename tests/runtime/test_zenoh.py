"""A rig node on real Zenoh sessions over loopback (multicast scouting off, explicit
endpoints): telemetry, configuration, commands, malformed input, replay."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh

from controller.law.presets import SIM_DEFAULT
from controller.protocol import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    ProtocolError,
    RegionParams,
    ReplayRequest,
    RigKeys,
    Status,
    TelemetryFrame,
    decode,
    encode,
)
from controller.protocol import telemetry as tm
from controller.runtime.limits import RuntimeLimits
from controller.runtime.link import zenoh_config
from controller.runtime.node import RigNode, simulated_rig
from tests.runtime.conftest import FaultyRig
from tests.waiting import wait_for

KEYS = RigKeys("rig-z")


class Listener:
    """A second Zenoh peer that records everything the rig says."""

    def __init__(self, endpoint: str, slow: float = 0.0) -> None:
        self.session = zenoh.open(zenoh_config(connect=[endpoint]))
        self.messages: list[Any] = []
        self.errors: list[str] = []
        self.slow = slow
        self._lock = threading.Lock()
        self.sub = self.session.declare_subscriber(KEYS.all, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(str(sample.key_expr), sample.payload.to_bytes())
        except ProtocolError as exc:
            self.errors.append(str(exc))
            return
        if self.slow and isinstance(msg, TelemetryFrame):
            time.sleep(self.slow)
        with self._lock:
            self.messages.append(msg)

    def of(self, kind: type) -> list[Any]:
        with self._lock:
            return [m for m in self.messages if isinstance(m, kind)]

    def wait_for(self, predicate: Callable[[], Any], timeout: float = 10.0) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            value = predicate()
            if value:
                return value
            time.sleep(0.02)
        raise AssertionError("condition not met in time")

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def replay(self, first: int, last: int, session: str = "") -> np.ndarray:
        replies = self.session.get(
            KEYS.replay,
            payload=encode(ReplayRequest(from_seq=first, to_seq=last, session_id=session)),
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=10.0,
        )
        frames = []
        for reply in replies:
            assert reply.ok is not None, reply.err
            frame = decode(KEYS.telemetry, reply.ok.payload.to_bytes())
            assert isinstance(frame, TelemetryFrame)
            frames.append(frame.samples)
        return np.concatenate(frames) if frames else np.zeros(0, dtype=tm.SAMPLE_DTYPE)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def node(endpoint: str) -> Iterator[RigNode]:
    rig = simulated_rig("passive")
    limits = RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0)  # not real-time
    with RigNode(
        "rig-z", rig, params=SIM_DEFAULT.replace(a_h=0.03), listen=[endpoint], limits=limits
    ) as n:
        yield n


@pytest.fixture
def listener(endpoint: str, node: RigNode) -> Iterator[Listener]:
    lis = Listener(endpoint)
    lis.wait_for(lambda: lis.of(Status))
    yield lis
    lis.close()


def command(lis: Listener, kind: str, session: str = "") -> CommandAck:
    cid = f"{kind}-{time.monotonic_ns()}"
    lis.put(KEYS.command, encode(Command(command_id=cid, kind=kind, session_id=session)))  # type: ignore[arg-type]
    acks = lis.wait_for(lambda: [a for a in lis.of(CommandAck) if a.command_id == cid])
    ack: CommandAck = acks[0]
    return ack


def test_telemetry_frames_are_contiguous_and_decode_with_the_protocol_alone(
    listener: Listener,
) -> None:
    listener.wait_for(lambda: len(listener.of(TelemetryFrame)) >= 30)
    frames = listener.of(TelemetryFrame)
    seq = np.concatenate([f.samples["seq"] for f in frames]).astype(np.int64)
    assert np.all(np.diff(seq) == 1)
    assert {f.session for f in frames} == {""}  # idle rigs stream too
    status = listener.of(Status)[-1]
    assert status.state == "idle" and status.loop.rate_hz == 1000.0
    assert status.arm is not None and min(status.arm) > 0.0  # the server draws the workspace


def test_session_configuration_and_acknowledgements(listener: Listener) -> None:
    ack = command(listener, "start", "sess-1")
    assert ack.accepted and ack.state == "running"
    listener.put(
        KEYS.config_request, encode(ConfigRequest(request_id="ok", params=RegionParams(a_h=0.04)))
    )
    listener.put(KEYS.config_request, b'{"request_id": "bad", "params": {"a_h": 0.9}}')
    good = listener.wait_for(lambda: [a for a in listener.of(ConfigAck) if a.request_id == "ok"])[0]
    assert good.accepted and good.params["a_h"] == 0.04
    # a canary after the malformed one, on the same key: once its answer is in, the
    # malformed request has been handled too, and it got none
    listener.put(
        KEYS.config_request,
        encode(ConfigRequest(request_id="far", params=RegionParams(a=5000.0, a_h=0.0, k1=20000.0))),
    )
    ack_far = listener.wait_for(
        lambda: [a for a in listener.of(ConfigAck) if a.request_id == "far"]
    )[0]
    assert not [a for a in listener.of(ConfigAck) if a.request_id == "bad"]  # malformed: dropped
    assert ack_far.accepted and (ack_far.params["a"], ack_far.params["k1"]) == (5000.0, 20000.0)
    stop = command(listener, "stop")
    assert stop.accepted
    frames = [f for f in listener.of(TelemetryFrame) if f.session == "sess-1"]
    assert frames
    events = {e.kind for e in listener.of(Event)}
    assert {"session_started", "config_applied", "session_ended"} <= events


def test_emergency_stop_over_zenoh(listener: Listener) -> None:
    command(listener, "start", "sess-e")
    time.sleep(0.2)
    ack = command(listener, "estop")
    assert ack.state == "estop"
    listener.wait_for(lambda: [e for e in listener.of(Event) if e.kind == "emergency_stop"])
    listener.wait_for(
        lambda: [
            f for f in listener.of(TelemetryFrame) if np.any(f.samples["flags"] & tm.FLAG_ESTOP)
        ]
    )
    assert not command(listener, "start", "sess-f").accepted
    assert command(listener, "reset").state == "idle"


def test_malformed_messages_are_counted_and_dropped(node: RigNode, listener: Listener) -> None:
    ticks_before = node.loop.stats.ticks
    bad = [
        (KEYS.command, b"\xff\x00garbage"),
        (KEYS.command, b'{"command_id": "x", "kind": "explode"}'),
        (KEYS.config_request, b"[]"),
        (KEYS.stored, b'{"session_id": ""}'),
    ]
    for key, payload in bad:
        listener.put(key, payload)
    replies = list(listener.session.get(KEYS.replay, payload=b"nonsense", timeout=5.0))
    assert replies and replies[0].err is not None
    listener.wait_for(lambda: node.core.counters.malformed >= len(bad) + 1)
    time.sleep(0.3)
    assert node.core.counters.malformed == len(bad) + 1
    assert node.core.state.value == "idle" and node.loop.error is None
    assert node.loop.stats.ticks > ticks_before + 200
    status = listener.wait_for(
        lambda: [s for s in listener.of(Status) if s.loop.malformed_messages == len(bad) + 1]
    )
    assert status


def test_nothing_is_lost_without_a_subscriber(endpoint: str, tmp_path: Any) -> None:
    """A whole session with nobody listening: every sample is journalled, from the
    session's first, and a late subscriber replays all of them."""
    limits = RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0)
    with RigNode("rig-z", simulated_rig("passive"), listen=[endpoint], limits=limits,
                 journal_dir=tmp_path / "journal") as node:  # fmt: skip
        core = node.core
        core.submit_command(Command(command_id="s", kind="start", session_id="alone"))
        wait_for(lambda: core.session_id == "alone" and core.session_first_seq is not None)
        first = core.session_first_seq
        assert first is not None
        wait_for(lambda: core.seq - first > 1500)
        core.submit_command(Command(command_id="t", kind="stop"))
        wait_for(lambda: "alone" in core.session_last)
        last = core.session_last["alone"]
        journal = core.journals["alone"]
        wait_for(lambda: journal.last_seq == last)  # the sender journalled every frame
        assert journal.first_seq == first
        lis = Listener(endpoint)
        try:
            got = lis.replay(first, last, "alone")
            assert np.array_equal(got["seq"], np.arange(first, last + 1))
            assert last - first + 1 > 1500
        finally:
            lis.close()


def test_a_stalled_subscriber_does_not_slow_the_loop_or_lose_samples(
    endpoint: str, node: RigNode
) -> None:
    slow = Listener(endpoint, slow=0.2)
    try:
        node.core.submit_command(Command(command_id="s", kind="start", session_id="slow"))
        time.sleep(2.0)
        node.core.submit_command(Command(command_id="t", kind="stop"))
        time.sleep(0.2)
        assert node.core.state.value == "idle" and node.core.counters.faults == 0
        assert node.core.counters.dropped_samples == 0
        ring = node.core.ring.collect(0, node.core.seq)
        seq = np.concatenate([f.samples["seq"] for f in ring if f.session == "slow"])
        fresh = Listener(endpoint)
        try:
            got = fresh.replay(int(seq[0]), int(seq[-1]), "slow")
            assert np.array_equal(got["seq"], seq)
        finally:
            fresh.close()
    finally:
        slow.close()


def test_an_overrun_streak_is_a_fault(endpoint: str) -> None:
    rig = FaultyRig(simulated_rig("passive"))
    with RigNode("rig-z", rig, listen=[endpoint]) as n:
        n.core.submit_command(Command(command_id="s", kind="start", session_id="late"))
        time.sleep(0.3)
        rig.read_delay = 0.002
        deadline = time.monotonic() + 5.0
        while n.core.state.value == "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert n.core.state.value == "stopped"
        assert n.core.stop_reason.startswith("overrun streak")


def test_replays_are_bounded_queued_and_answered_off_the_callback_thread(
    endpoint: str, node: RigNode
) -> None:
    from controller.runtime import link

    node.core.submit_command(Command(command_id="s", kind="start", session_id="many"))
    time.sleep(1.0)
    lis = Listener(endpoint)
    try:
        ticks = node.loop.stats.ticks
        answers: list[tuple[int, int]] = []  # (samples, errors) per query
        lock = threading.Lock()

        def ask() -> None:
            replies = lis.session.get(
                KEYS.replay,
                payload=encode(ReplayRequest(from_seq=0, to_seq=10_000_000, session_id="many")),
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=10.0,
            )
            n = errors = 0
            for reply in replies:
                if reply.ok is None:
                    errors += 1
                else:
                    n += len(decode(KEYS.telemetry, reply.ok.payload.to_bytes()))  # type: ignore[arg-type]
            with lock:
                answers.append((n, errors))

        threads = [threading.Thread(target=ask) for _ in range(10)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30.0)
        assert len(answers) == 10
        # At most REPLAY_PER_SESSION queries of one session wait; the others are refused at once.
        served = [n for n, errors in answers if errors == 0]
        assert 1 <= len(served) <= link.REPLAY_PER_SESSION + 1
        assert sum(1 for _, errors in answers if errors) == 10 - len(served)
        assert all(0 < n <= link.REPLAY_MAX_SAMPLES for n in served)
        assert node.link is not None and node.link.replays.refused >= 10 - len(served)
        assert node.loop.stats.ticks > ticks  # the loop kept ticking
        assert node.loop.is_alive()
    finally:
        lis.close()


def test_a_restarted_controller_reloads_its_journals_and_offers_them(
    endpoint: str, tmp_path: Any
) -> None:
    from controller.protocol import StoredAck

    limits = RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0)
    journal = tmp_path / "journal"
    with RigNode("rig-z", simulated_rig("passive"), listen=[endpoint], limits=limits,
                 journal_dir=journal) as first:  # fmt: skip
        first.core.submit_command(Command(command_id="s", kind="start", session_id="crash"))
        time.sleep(1.0)
        # The process dies here with the session open: nobody stops it or stores it.
    files = list(journal.glob("rig-z.crash.rtj"))
    assert files
    with RigNode("rig-z", simulated_rig("passive"), listen=[endpoint], limits=limits,
                 journal_dir=journal) as again:  # fmt: skip
        assert set(again.reloaded) == {"crash"}
        held = again.reloaded["crash"]
        lo, hi = held.first_seq, held.last_seq
        assert lo is not None and hi is not None and hi - lo > 500
        lis = Listener(endpoint)
        try:
            offer = lis.wait_for(
                lambda: [
                    e
                    for e in lis.of(Event)
                    if e.session_id == "crash" and e.snapshot.get("journal")
                ]
            )[0]
            assert offer.kind == "session_ended" and offer.snapshot["last_seq"] == hi
            got = lis.replay(lo, hi, "crash")  # the new process serves the old session
            assert np.array_equal(got["seq"], np.arange(lo, hi + 1))
            lis.put(KEYS.stored, encode(StoredAck(session_id="crash", up_to_seq=hi)))
            lis.wait_for(lambda: not files[0].exists())
            assert "crash" not in again.core.journals
        finally:
            lis.close()


def test_a_failing_journal_does_not_silence_the_rig(endpoint: str, tmp_path: Any) -> None:
    """A journal that raises (a full disk) is counted; the frames, the acks and the status
    still go out: the sender thread carries the rig's answers, it must not die."""
    limits = RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0)
    with RigNode("rig-z", simulated_rig("passive"), listen=[endpoint], limits=limits,
                 journal_dir=tmp_path / "journal") as node:  # fmt: skip
        lis = Listener(endpoint)
        try:
            lis.wait_for(lambda: lis.of(Status))
            assert command(lis, "start", "full").accepted
            journal = lis.wait_for(lambda: node.core.journals.get("full"))

            def full(*_: Any) -> bool:
                raise OSError(28, "No space left on device")

            journal.append = full
            sent = node.core.counters.frames_sent
            lis.wait_for(lambda: node.core.counters.extra.get("journal_errors", 0) > 10)
            assert command(lis, "stop").accepted  # the ack still comes
            lis.wait_for(lambda: node.core.counters.frames_sent > sent + 100)
            assert node.sender is not None and node.sender.is_alive()
        finally:
            lis.close()
