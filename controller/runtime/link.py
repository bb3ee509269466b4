"""The Zenoh side of a rig: publishers, subscribers, the replay queryable and liveliness.

Every callback decodes with :func:`controller.protocol.decode`; anything malformed is
counted and dropped. Nothing here ever blocks the control loop: publishing happens on the
sender thread, and telemetry uses ``CongestionControl.DROP`` so a slow subscriber cannot
hold the sender either (the ring and the journal keep what was not delivered).

Replay queries never compete with the loop: the queryable's callback only queues them
(a full queue, or too many from one session, is answered "busy" at once) and one
:class:`ReplayServer` thread at the lowest OS priority answers them, at most
:data:`REPLAY_MAX_SAMPLES` samples per query, read lazily from the journal and the ring,
paced to :data:`REPLAY_RATE` samples per second.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from collections import deque
from collections.abc import Iterator
from typing import Any

import zenoh

from controller.law import radii
from controller.protocol import (
    SERVER_ALIVE,
    Command,
    ConfigRequest,
    ProtocolError,
    ReplayRequest,
    RigKeys,
    StoredAck,
    decode,
    encode,
)
from controller.protocol.live import STATE_RATE_HZ, live_state
from controller.protocol.messages import (
    CommandAck,
    ConfigAck,
    Event,
    LoopStats,
    Status,
)
from controller.protocol.ranges import subtract
from controller.protocol.telemetry import TelemetryFrame
from controller.protocol.transport import zenoh_config
from controller.runtime.core import ControlCore
from controller.runtime.frames import trim
from controller.runtime.loop import FixedRateLoop

__all__ = ["ReplayServer", "RigLink", "Sender", "zenoh_config"]

#: Most samples one replay query is answered with; the requester asks again from where the
#: answer stopped (the server asks in pieces of 100 000).
REPLAY_MAX_SAMPLES = 200_000
#: Samples per second the replay thread sends at most (200 × the 1 kHz production rate).
REPLAY_RATE = 200_000.0
#: Queries waiting at most, in all and per session; beyond, answered "busy" at once.
REPLAY_QUEUE = 16
REPLAY_PER_SESSION = 2
#: Ticks the status's jitter figures cover (the newest; 2 s at 1 kHz): a short sort on the
#: sender thread, which holds the interpreter lock the loop needs.
STATUS_WINDOW = 2000


class ReplayServer(threading.Thread):
    """Answers replay queries on its own low-priority thread, bounded in size and rate."""

    def __init__(self, core: ControlCore, key: str) -> None:
        super().__init__(name=f"replay-{core.rig_id}", daemon=True)
        self.core, self.key = core, key
        self._queue: deque[tuple[Any, ReplayRequest]] = deque()
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._halt = threading.Event()
        self.served = self.refused = self.samples = 0

    def offer(self, query: Any, request: ReplayRequest) -> bool:
        """Queue a query; ``False`` (answer "busy") when the queue or the session's share of
        it is full."""
        with self._lock:
            mine = sum(1 for _, r in self._queue if r.session_id == request.session_id)
            if len(self._queue) >= REPLAY_QUEUE or mine >= REPLAY_PER_SESSION:
                self.refused += 1
                return False
            self._queue.append((query, request))
        self._ready.set()
        return True

    def stop(self) -> None:
        self._halt.set()
        self._ready.set()

    def run(self) -> None:
        with contextlib.suppress(OSError, AttributeError):  # lowest priority: this thread only
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        while not self._halt.is_set():
            self._ready.wait(0.5)
            with self._lock:
                item = self._queue.popleft() if self._queue else None
                if not self._queue:
                    self._ready.clear()
            if item is None:
                continue
            query, request = item
            try:
                self._answer(query, request)
            except Exception:  # a query that went away: nothing to do
                self.core.counters.extra["replay_errors"] = (
                    self.core.counters.extra.get("replay_errors", 0) + 1
                )
            finally:
                with contextlib.suppress(Exception):
                    query.drop()  # the final reply
        with self._lock:
            pending = list(self._queue)
            self._queue.clear()
        for query, _ in pending:
            with contextlib.suppress(Exception):
                query.reply_err(b"rig shutting down")
                query.drop()

    def _answer(self, query: Any, request: ReplayRequest) -> None:
        last = min(request.to_seq, request.from_seq + REPLAY_MAX_SAMPLES - 1)
        start, sent = time.monotonic(), 0
        for frame in frames_for(self.core, request.from_seq, last, request.session_id):
            if self._halt.is_set():
                return
            query.reply(self.key, encode(frame))
            sent += len(frame)
            ahead = sent / REPLAY_RATE - (time.monotonic() - start)
            time.sleep(max(0.0, ahead))  # also yields the interpreter to the loop
        self.served += 1
        self.samples += sent


def frames_for(core: ControlCore, first: int, last: int, session: str) -> Iterator[TelemetryFrame]:
    """The frames a rig still holds for ``[first, last]`` (of ``session`` only, when given),
    lazily and in order: the session's journal (every frame the sender handled), then what
    only the ring holds. Memory stays a frame at a time."""
    journals = (
        [core.journals[session]]
        if session and session in core.journals
        else ([] if session else list(core.journals.values()))
    )
    covered: list[tuple[int, int]] = []
    for journal in journals:
        covered.extend(journal.spans(first, last))
        yield from journal.iter_frames(first, last)
    covered.sort()
    for frame in core.ring.collect(first, last):
        if session and frame.session != session:
            continue
        for lo, hi in subtract((frame.first_seq, frame.last_seq), covered):
            part = trim(frame, lo, hi)
            if part is not None:
                yield part


class RigLink:
    """Declares everything a rig offers on Zenoh and publishes from the sender thread."""

    def __init__(self, session: zenoh.Session, core: ControlCore) -> None:
        self.session = session
        self.core = core
        self.keys = RigKeys(core.rig_id)
        k = self.keys
        self.telemetry = session.declare_publisher(
            k.telemetry, congestion_control=zenoh.CongestionControl.DROP
        )
        self.state = session.declare_publisher(  # live views only, never stored
            k.state, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._subs = [
            session.declare_subscriber(k.config_request, self._on_config),
            session.declare_subscriber(k.command, self._on_command),
            session.declare_subscriber(k.stored, self._on_stored),
        ]
        self.replays = ReplayServer(core, k.replay)
        self.replays.start()
        self._queryable = session.declare_queryable(k.replay, self._on_replay)
        self._token = session.liveliness().declare_token(k.alive)
        self._server = session.liveliness().declare_subscriber(
            SERVER_ALIVE, self._on_server, history=True
        )

    def _decode(self, sample: Any) -> Any:
        try:
            return decode(str(sample.key_expr), sample.payload.to_bytes())
        except ProtocolError:
            self.core.count_malformed()
            return None

    def _on_config(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample)
        if isinstance(msg, ConfigRequest):
            self.core.submit_config(msg)

    def _on_command(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample)
        if isinstance(msg, Command):
            self.core.submit_command(msg)

    def _on_stored(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample)
        if isinstance(msg, StoredAck):
            self.core.stored(msg.session_id, msg.up_to_seq)

    def _on_server(self, sample: zenoh.Sample) -> None:
        self.core.server_presence(sample.kind == zenoh.SampleKind.PUT)

    def _on_replay(self, query: zenoh.Query) -> None:
        """Queue the query for the replay thread (never served on this callback thread)."""
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = decode(self.keys.replay, payload)
            if not isinstance(request, ReplayRequest):
                raise ProtocolError("not a replay request")
        except ProtocolError as exc:
            self.core.count_malformed()
            query.reply_err(str(exc).encode())
            return
        if not self.replays.offer(query, request):
            query.reply_err(b"busy: too many replay queries waiting; ask again later")

    def publish(self, message: Any) -> None:
        k = self.keys
        keys: dict[type, str] = {
            ConfigAck: k.config_ack,
            CommandAck: k.command_ack,
            Event: k.event,
            Status: k.status,
        }
        key = keys[type(message)]
        self.session.put(key, encode(message))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._queryable.undeclare()
        self.replays.stop()
        self.replays.join(timeout=2.0)
        self._server.undeclare()
        self._token.undeclare()
        self.telemetry.undeclare()
        self.state.undeclare()


class Sender(threading.Thread):
    """Publishes frames, journals session frames, sends acks and events, and the status."""

    def __init__(
        self, core: ControlCore, link: RigLink, loop: FixedRateLoop, status_period: float = 0.2
    ) -> None:
        super().__init__(name=f"sender-{core.rig_id}", daemon=True)
        self.core, self.link, self.loop = core, link, loop
        self.status_period = status_period
        self.state_period = 1.0 / STATE_RATE_HZ
        #: Sessions whose journal a previous process left (reloaded at start): offered to
        #: the server every ``offer_period`` s until it has stored them and says so.
        self.offers: set[str] = set()
        self.offer_period = 5.0
        self._radii: tuple[Any, tuple[float, float, float]] | None = None
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()
        self.core.wake.set()

    def status(self) -> Status:
        core, stats = self.core, self.loop.stats
        summary = stats.summary(STATUS_WINDOW, work=False)
        c = core.counters
        return Status(
            rig=core.rig_id,
            state=core.state.value,
            session_id=core.session_id,
            seq=core.seq,
            t=core._last_stamp if core._last_stamp > -1e300 else 0.0,
            stop_reason=core.stop_reason,
            fault=core.fault_detail,
            torque_off=core.torque_off,
            params=core.params.to_dict(),
            exercise=core.exercise,
            **core.kinematics.status(),  # a 2-link arm's links, or a gantry's kind and reach
            loop=LoopStats(
                rate_hz=1e9 / stats.period_ns,
                ticks=stats.ticks,
                period_mean_us=summary["period_mean_us"],
                jitter_p50_us=summary["jitter_p50_us"],
                jitter_p99_us=summary["jitter_p99_us"],
                jitter_max_us=summary["jitter_max_us"],
                overruns=stats.overruns,
                queue_depth=len(core.handoff),
                dropped_samples=c.dropped_samples,
                frames_sent=c.frames_sent,
                frames_held=len(core.ring),
                malformed_messages=c.malformed,
                faults=c.faults,
                tick_errors=c.tick_errors,
            ),
        )

    def publish_state(self) -> None:
        """The newest sample as a :class:`~controller.protocol.live.LiveState` (never lets an
        error reach the sender loop: the live view is a convenience, the frames the record)."""
        core = self.core
        try:
            sample = core.builder.latest()
            if sample is None:
                return
            params = core.params
            if self._radii is None or self._radii[0] is not params:
                r = radii(params)
                self._radii = (params, (r.a_h, r.a_r, r.a_t))
            message = live_state(
                sample[0],
                rig=core.rig_id,
                session_id=core.session_id,
                state=core.state.value,
                wall=time.time(),
                radii=self._radii[1],
                arm=core.kinematics.live_arm(),
            )
            self.link.state.put(encode(message))
        except Exception:  # a malformed sample or a closed session: skip this one
            core.counters.extra["state_errors"] = core.counters.extra.get("state_errors", 0) + 1

    def _count(self, what: str) -> None:
        extra = self.core.counters.extra
        extra[what] = extra.get(what, 0) + 1

    def _drain(self) -> bool:
        """Send every frame handed off (journalled first) and every queued message. A frame
        or message that raises is counted (``sender_errors``, ``journal_errors``) and the
        rest still go: nothing here may stop the sender, which carries the rig's acks."""
        busy = False
        handoff = self.core.handoff
        while handoff:
            frame, journal = handoff.popleft()
            busy = True
            try:
                payload = encode(frame)
            except Exception:
                self._count("sender_errors")
                continue
            if journal is not None:
                try:
                    journal.append(frame, payload)
                except Exception:  # a full or failing disk: the frame still goes out
                    self._count("journal_errors")
            try:
                self.link.telemetry.put(payload)
                self.core.counters.frames_sent += 1
            except Exception:
                self._count("sender_errors")
        while True:
            try:
                message = self.core.outbox.get_nowait()
            except queue.Empty:
                break
            busy = True
            try:
                self.link.publish(message)
            except Exception:
                self._count("sender_errors")
        return busy

    def offer_journals(self) -> None:
        """Tell the server of each reloaded journal still held: a ``session_ended`` event
        with ``snapshot["journal"] = True`` and the journal's sample range."""
        core = self.core
        for session in sorted(self.offers):
            journal = core.journals.get(session)
            if journal is None:  # the server stored it all: dropped
                self.offers.discard(session)
                continue
            self.link.publish(
                Event(
                    kind="session_ended",
                    t=0.0,
                    seq=core.seq,
                    session_id=session,
                    detail="controller restarted",
                    snapshot={
                        "journal": True,
                        "first_seq": journal.first_seq,
                        "last_seq": journal.last_seq,
                    },
                )
            )

    def run(self) -> None:
        next_offer = time.monotonic()
        next_status = next_state = time.monotonic()
        wake = self.core.wake
        while not self._halt.is_set():
            wake.wait(max(0.0, min(next_status, next_state) - time.monotonic()))
            wake.clear()
            self._drain()
            now = time.monotonic()
            if now >= next_state:
                self.publish_state()
                next_state += self.state_period
                if next_state <= now:  # late: the next one a full period from now
                    next_state = now + self.state_period
            if now >= next_status:
                next_status = now + self.status_period
                try:
                    self.link.publish(self.status())
                except Exception:
                    self._count("sender_errors")
            if self.offers and now >= next_offer:
                next_offer = now + self.offer_period
                try:
                    self.offer_journals()
                except Exception:
                    self._count("sender_errors")
        self._drain()
