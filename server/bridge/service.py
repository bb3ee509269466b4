"""The bridge between the rigs on Zenoh and the server's database: telemetry ingest,
events, sessions' ends, and the configuration requests and commands the server sends.

It is put together from parts, each in its own module:

* :mod:`server.bridge.bus` — the Zenoh session: subscriptions, requests and their acks;
* :mod:`server.bridge.tracker` — the rig is the authority on its sessions: a state
  machine decides what an event, a flagged sample, a status or silence may do to a session;
* :mod:`server.bridge.guard` — each message checked against the rig's own sequence;
* :mod:`server.bridge.writer` — chunks written, acknowledged, retried with backoff;
* :mod:`server.bridge.gaps` — what is missing asked of the rig again (replays);
* :mod:`server.bridge.presence` — a rig is alive while its status or telemetry comes;
* :mod:`server.bridge.collector` — the figures for Prometheus.

Zenoh callbacks only decode and enqueue; one worker thread (here) owns the ingest state and
the database writes, so the order of frames and events is kept. Nothing the rig still holds
is given up: what is missing is asked for again until it is stored, the rig answers
completely that it no longer holds it, or the rig has been away for longer than
``Settings.rig_journal_wait_s``; a session finalised with samples missing is audited
(``session_incomplete``). Storage is lossless: samples are acknowledged to the rig only once
committed; a message whose handling the database refused waits, with every later one, until
a retry succeeds.

Sessions always end, and say why: when the rig reports a stop (its event or the first
sample flagged stopped, confirmed by its status, or its status itself), when it is silent
for longer than the grace period, when it comes back without the session (its controller
restarted) or offers the journal of a session it no longer runs. Each end is written to the
audit trail.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray
from sqlalchemy import delete, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, object_session

from controller.protocol import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
    RegionParams,
    RigKeys,
    Status,
    TelemetryFrame,
)
from controller.protocol.telemetry import SAMPLE_DTYPE
from server.audit.service import record
from server.bridge import guard
from server.bridge.bus import BusAdapter
from server.bridge.collector import BridgeCollector
from server.bridge.gaps import GapFiller
from server.bridge.guard import SequenceClock
from server.bridge.ingest import SessionTrack
from server.bridge.presence import RigPresence
from server.bridge.requests import RequestLog
from server.bridge.shard import Shard
from server.bridge.tracker import (
    SETTLE_S,
    Action,
    Claim,
    Outcome,
    Phase,
    RigView,
    SessionTracker,
)
from server.bridge.writer import MAX_PENDING_SAMPLES, ChunkWriter
from server.db import Database, utcnow
from server.rigs.models import Rig
from server.sessions import service
from server.sessions.models import SessionEvent, SessionState, TelemetryChunk, TherapySession
from server.settings import Settings

log = logging.getLogger("rehab.bridge")
LIVE_STRIDE = 20  # live views keep the samples whose seq is a multiple of 20 (50 Hz at 1 kHz)
LIVE_SECONDS = 30.0  # of live history per rig, rig time
LIVE_FRAMES = 2400  # frames of live history per rig at most (30 s at 4 kHz)
LOST_GRACE_S = 15.0  # s without a rig's status or telemetry before its session is aborted
MAX_DEFERRED = 200_000  # messages waiting for the database
#: s an ingest worker looks for the record of a configuration request another process sent
#: (server.bridge.requests) before it refuses the rig's answer as unknown.
REQUEST_WAIT_S = 5.0
#: Stop reasons of the rig's safety stops (the patient's movement): the session is
#: ``stopped`` and counts for progress; any other stop (fault, emergency) is ``aborted``.
SAFETY_STOPS = ("entered SS-SR", "force limit", "speed limit")


@dataclass
class Counters:
    frames: int = 0
    samples: int = 0
    samples_stored: int = 0
    chunks: int = 0
    gaps_detected: int = 0
    gap_samples_filled: int = 0
    replay_requests: int = 0
    replay_failures: int = 0  # replays without a complete answer (timeout, busy, no rig)
    malformed: int = 0
    unknown_session: int = 0
    storage_failures: int = 0
    storage_retries: int = 0
    sessions_closed: int = 0
    db_write_seconds: float = 0.0
    db_writes: int = 0
    started: float = field(default_factory=time.monotonic)


@dataclass
class LiveRig:
    """What a live view needs of one rig."""

    samples: deque[tuple[str, NDArray[np.void]]] = field(
        default_factory=lambda: deque(maxlen=LIVE_FRAMES)
    )  # (session, decimated samples) per frame, the last LIVE_SECONDS
    status: Status | None = None
    session_id: str = ""
    last_status_write: float = 0.0
    last_status: float = 0.0
    online: bool = False


@dataclass(frozen=True)
class ConfigRecord:
    """A configuration request the server sent: to which rig, for whom and why (the audit
    trail's), and the values it asked for (``RegionParams.changes()``)."""

    rig_id: str
    user: str
    reason: str
    changes: dict[str, Any]


class Bridge:
    """Start with :meth:`start`, stop with :meth:`stop`.

    Three ways to run it (docs/scaling.md): the whole bridge in the server (the default);
    the API's part only (``Settings.ingest`` false: commands, configuration requests and
    live views, nothing stored, each request recorded in the database for the ingest,
    :mod:`server.bridge.requests`); the ingest's part (``rehab ingest``: ``peers`` true,
    the rigs of ``shard`` only, requests sent by other processes read from the database)."""

    def __init__(
        self, settings: Settings, db: Database, *, shard: Shard | None = None, peers: bool = False
    ) -> None:
        self.settings = settings
        self.db = db
        #: This process stores telemetry, events and sessions' ends (``Settings.ingest``).
        self.stores = settings.ingest
        #: The rigs this bridge stores (server.bridge.shard); every rig by default.
        self.shard = shard or Shard.parse(settings.ingest_shard, settings.ingest_rigs)
        #: Other server processes send the rigs' commands and configuration requests.
        self.peers = peers
        self.requests = RequestLog(db)
        self._awaiting: list[tuple[float, str, Event]] = []  # (until, rig, config_applied)
        self.counters = Counters()
        self.tracks: dict[str, SessionTrack] = {}
        self.live: dict[str, LiveRig] = {}
        self._queue: queue.SimpleQueue[tuple[str, str, Any]] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self._worker: threading.Thread | None = None
        self.running = False
        self._deferred: deque[tuple[str, str, Any]] = deque()
        self.bus = BusAdapter(settings, self._post, self._malformed)
        self.writer = ChunkWriter(
            settings, db, self.bus, self.counters, self._refused, _metric_storage_failure
        )
        self.gaps = GapFiller(
            self.bus,
            self.tracks,
            self.counters,
            self._post,
            self._rig_stopped,
            self._close_away,
            lambda rig, kind: self._refused(rig, kind, "a replayed frame outside the range"),
        )
        self._unknown: set[str] = set()  # session ids of frames that are not ours
        self._requests: dict[str, ConfigRecord] = {}  # configuration requests sent, by id
        self._issued: dict[str, str] = {}  # command id → rig, of the commands sent
        self._orphans: dict[str, set[str]] = {}  # rig → sessions aborted for lost contact
        self._clocks: dict[str, SequenceClock] = {}  # rig → its sequence (server.bridge.guard)
        self._started = time.monotonic()
        grace = float(getattr(settings, "rig_lost_grace_s", LOST_GRACE_S))
        self.presence = RigPresence(settings.rig_offline_s, grace, self._started)
        self.tracker = SessionTracker()  # the rig is the authority (server.bridge.tracker)
        #: s between checks that a session a rig's status runs is running on the server too
        #: (``None``: never; a test of the therapist's Stop turns it off).
        self.reconcile_s: float | None = 2.0
        self._checked: dict[str, float] = {}  # session → when its record was last checked
        self._ran: OrderedDict[str, float] = OrderedDict()  # session → last status running it
        self._stopping: dict[str, float] = {}  # session → when the rig was last told to stop

    # ------------------------------------------------------------------ lifecycle

    @property
    def session(self) -> zenoh.Session | None:
        """The server's Zenoh session (``None`` before :meth:`start`, after :meth:`stop`)."""
        return self.bus.session

    @property
    def storage_error(self) -> str:
        """Why database writes fail now; ``""`` when they succeed."""
        return self.writer.storage_error

    def start(self) -> Bridge:
        self.bus.open()
        if self.stores:
            self._load_open_sessions()
            with self.db.writer() as db:  # online again once their status or telemetry comes
                for row in db.scalars(select(Rig).where(Rig.online.is_(True))):
                    if self.shard.owns(row.id):
                        row.online = False
                db.commit()
        self.bus.subscribe(None if self.shard.everything else self.shard)
        if self.stores and not self.shard.everything:
            # Rigs known from before (and those with sessions to finish) before they speak.
            with self.db.sessions() as db:
                known = set(db.scalars(select(Rig.id)))
            for rig in sorted(known | {t.rig_id for t in self.tracks.values()}):
                self.bus.follow(rig)
        self._worker = threading.Thread(target=self._run, name="bridge-worker", daemon=True)
        self._worker.start()
        self.running = True
        return self

    def stop(self) -> None:
        """Stop the worker, store what is pending, then leave the bus."""
        self.running = False
        self._halt.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        for track in list(self.tracks.values()):
            try:
                while track.pending and track.peek_chunks(1 << 30, MAX_PENDING_SAMPLES):
                    self.writer.flush([track], force=True)
            except SQLAlchemyError:  # still on the rig: replayed after the restart
                log.warning("could not store what was pending of %s", track.session_id)
        self.bus.close()

    def _load_open_sessions(self) -> None:
        """Sessions still recording, or ended but not yet complete, from the database."""
        with self.db.sessions() as db:
            rows = db.scalars(
                select(TherapySession).where(
                    TherapySession.state != SessionState.CREATED.value,
                    TherapySession.metrics.is_(None),
                )
            )
            for row in rows:
                if not self.shard.owns(row.rig_id):
                    continue  # another worker's (server.bridge.shard)
                self.tracks[row.id] = _stored_track(db, row)
                running = row.state == SessionState.RUNNING.value
                self.tracker.follow(
                    row.id,
                    row.rig_id,
                    Phase.RUNNING if running else Phase.ENDED,
                    end_seq=row.last_seq,
                )

    # ------------------------------------------------------------------ requests

    def _post(self, kind: str, rig: str, message: Any) -> None:
        """Hand a message to the worker (from Zenoh callbacks and replay threads)."""
        self._queue.put((kind, rig, message))

    def _malformed(self, rig: str, kind: str) -> None:
        """A message whose key or payload did not decode (server.bridge.bus)."""
        self.counters.malformed += 1
        _metric_violation(rig, kind)

    def command(
        self, rig_id: str, kind: str, session_id: str = "", timeout: float = 3.0
    ) -> CommandAck:
        """Send a command and wait for its acknowledgement (``TimeoutError`` if none)."""
        cid = uuid.uuid4().hex[:16]
        if not self.stores:  # the ingest, in another process, hears the acknowledgement
            self.requests.remember(cid, rig_id, kind)
        with self._lock:  # only the acknowledgements of commands sent are taken
            self._issued[cid] = rig_id
            while len(self._issued) > 1000:
                self._issued.pop(next(iter(self._issued)))
        command = Command(command_id=cid, kind=kind, session_id=session_id)  # type: ignore[arg-type]
        ack: CommandAck = self.bus.request(RigKeys(rig_id).command, command, cid, timeout)
        return ack

    def configure(
        self,
        rig_id: str,
        *,
        params: RegionParams | None = None,
        exercise: Exercise | None = None,
        session_id: str = "",
        reason: str = "",
        user: str = "",
        ramp_s: float = 2.0,
        timeout: float = 3.0,
        within: Session | None = None,
    ) -> ConfigAck:
        """Send a configuration request and wait for the rig's acknowledgement. ``reason``
        is for the caller's audit trail only: the bus carries ids and parameters, never it.
        Without the ingest, the request is recorded for it in ``within`` (the caller's unit
        of work, committed with it: it may hold SQLite's write lock) or a transaction of
        its own."""
        rid = uuid.uuid4().hex[:16]
        changes = params.changes() if params is not None else {}
        if not self.stores:  # the ingest, in another process, hears the config_applied
            self.requests.remember(
                rid, rig_id, "config", user=user, reason=reason, changes=changes, within=within
            )
        with self._lock:  # what was asked, by whom and why: the only source of a change
            self._requests[rid] = ConfigRecord(rig_id, user[:100], reason[:500], changes)
            while len(self._requests) > 1000:
                self._requests.pop(next(iter(self._requests)))
        request = ConfigRequest(
            request_id=rid,
            session_id=session_id,  # the session a start will name (RuntimeLimits)
            params=params,
            exercise=exercise,
            ramp_s=ramp_s,
            user=user[:100],
        )
        ack: ConfigAck = self.bus.request(RigKeys(rig_id).config_request, request, rid, timeout)
        return ack

    def send_config(
        self, session: TherapySession, params: Any, reason: str, user: str
    ) -> ConfigAck:
        """Ask the rig of a running session to take new region parameters (``LawParams``)."""
        values = {k: v for k, v in params.to_dict().items() if k in RegionParams.model_fields}
        return self.configure(
            session.rig_id,
            params=RegionParams(**values),
            reason=reason,
            user=user,
            within=object_session(session),
        )

    def track_session(self, session_id: str, rig_id: str, first_seq: int | None) -> None:
        """Start recording a session whose start the rig has acknowledged."""
        self._queue.put(("track", rig_id, (session_id, first_seq)))

    def abandon(self, session_id: str) -> None:
        """The server closed a running session without the rig (it did not answer): stop
        recording it at the newest sample received; what is missing up to there is still
        asked for, then the session is finalised."""
        self._queue.put(("abandon", "", session_id))

    def live_samples(
        self, rig_id: str, after_seq: int = -1, session_id: str | None = None
    ) -> NDArray[np.void]:
        """Recent decimated samples of a rig (of one session only, when given), oldest
        first: the last :data:`LIVE_SECONDS`, or those after ``after_seq`` (read from the
        newest frame back, so a live view's 20 Hz poll costs what is new, not the history)."""
        live = self.live.get(rig_id)
        parts: list[NDArray[np.void]] = []
        for sid, s in reversed(list(live.samples) if live is not None else []):
            if after_seq >= 0 and int(s["seq"][-1]) <= after_seq:
                break
            if session_id is None or sid == session_id:
                parts.append(s)
        if not parts:
            return np.zeros(0, dtype=SAMPLE_DTYPE)
        samples = np.concatenate(parts[::-1])
        return samples[samples["seq"] > after_seq] if after_seq >= 0 else samples

    # ------------------------------------------------------------------ worker

    def _run(self) -> None:
        next_flush = time.monotonic()
        while not self._halt.is_set():
            try:
                item: tuple[str, str, Any] | None = self._queue.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                self._dispatch(item)
            now = time.monotonic()
            if now >= next_flush:
                next_flush = now + 0.2
                try:
                    self._housekeeping(now)
                except Exception:
                    log.exception("bridge housekeeping failed")

    def _dispatch(self, item: tuple[str, str, Any]) -> None:
        """Handle one message in order; one the database refused waits (with every later
        one) in :attr:`_deferred` until a retry succeeds: nothing is dropped."""
        if self._deferred:
            if len(self._deferred) >= MAX_DEFERRED:
                dropped = self._deferred.popleft()  # telemetry comes back by replay
                log.error("deferred queue full: dropped a %s message of %s", *dropped[:2])
            self._deferred.append(item)
            return
        try:
            self._handle(*item)
        except SQLAlchemyError as exc:
            self.writer.failed("message", exc)
            self._deferred.append(item)
        except Exception:
            log.exception("bridge failed on %s from %s", item[0], item[1])

    def _handle(self, kind: str, rig: str, message: Any) -> None:
        if kind == "rig":  # a rig of this shard appeared (server.bridge.bus)
            self.bus.follow(rig)
            return
        if not self.stores and kind not in ("telemetry", "status"):
            return  # the ingest, in its own process, records it
        if kind == "telemetry":
            self._on_frame(rig, message)
        elif kind == "status":
            self._on_status(rig, message)
        elif kind == "event":
            self._on_event(rig, message)
        elif kind == "command_ack":
            self._on_command_ack(rig, message)
        elif kind == "track":
            session_id, first_seq = message
            new = self.tracks.setdefault(session_id, SessionTrack(session_id, rig))
            if first_seq is not None:
                new.first_seq = first_seq
            self.tracker.follow(session_id, rig)
        elif kind == "abandon":
            gone = self.tracks.get(message)
            if gone is not None and (gone.last_seq is None or gone.last_seq < 0):
                gone.last_seq = gone.max_seen
            self.tracker.ended(message, gone.max_seen if gone is not None else None)
        elif kind == "replayed":
            self.gaps.replayed(*message)
        elif kind == "disputed":
            self._on_disputed(rig, *message)

    # ------------------------------------------------------------------ messages

    def _live(self, rig: str) -> LiveRig:
        live = self.live.get(rig)
        if live is None:
            live = self.live[rig] = LiveRig()
        return live

    def _refused(self, rig: str, kind: str, what: str) -> None:
        """A message that breaks the protocol's checks (server.bridge.guard): counted in
        ``rehab_protocol_violations``, logged, dropped."""
        _metric_violation(rig, kind)
        log.warning("refused from rig %s (%s): %s", rig, kind, what)

    def _on_frame(self, rig: str, frame: TelemetryFrame) -> None:
        # Sequence numbers are checked once the rig's status has been heard (it comes 5
        # times a second), so a server back after a long absence does not refuse the stream.
        now = time.monotonic()
        clock = self._clocks.get(rig)
        violation = guard.frame_violation(rig, frame.rig, frame.first_seq, clock, now)
        if violation is not None:
            self._refused(rig, violation, f"frame {frame.rig!r} seq {frame.first_seq}+{len(frame)}")
            return
        if clock is not None:
            clock.saw(frame.last_seq, now)
        self._heard(rig, now)
        self.counters.frames += 1
        self.counters.samples += len(frame)
        live = self._live(rig)
        kept = frame.samples[frame.samples["seq"] % LIVE_STRIDE == 0]  # a copy
        if kept.size:
            history = live.samples
            newest = float(kept["t"][-1])
            if history and float(history[-1][1]["t"][-1]) > newest:
                history.clear()  # the rig's clock started again (a restarted controller)
            history.append((frame.session, kept))
            while float(history[0][1]["t"][-1]) < newest - LIVE_SECONDS:
                history.popleft()
        live.session_id = frame.session
        if not frame.session or not self.stores:
            return
        track = self.tracks.get(frame.session)
        if track is None:
            if frame.session in self._unknown:
                return
            with self.db.sessions() as db:
                row = db.get(TherapySession, frame.session)
                usable = row is not None and row.rig_id == rig and row.metrics is None
                if self.peers and usable and row is not None and row.state == "created":
                    return  # started by an API process that has not yet recorded it: later
                if row is None or not usable or row.state != SessionState.RUNNING.value:
                    # Not one of ours, of another rig, or finished already: counted, dropped.
                    self.counters.unknown_session += 1
                    _metric_violation(rig, "unknown-session")
                    if len(self._unknown) < 10_000:
                        self._unknown.add(frame.session)
                    return
                track = SessionTrack(row.id, rig, first_seq=row.first_seq, last_seq=row.last_seq)
                self.tracks[row.id] = track
                self.tracker.follow(row.id, rig)
        if track.rig_id != rig:
            self.counters.unknown_session += 1
            _metric_violation(rig, "unknown-session")
            return
        if track.add(frame.samples) is not None:
            self._rig_stopped(track)

    def _unsettled(self, session_id: str) -> bool:
        """A status that runs the session came less than ``SETTLE_S`` ago: one that says it
        does not is not believed yet (server.bridge.tracker)."""
        return time.monotonic() - self._ran.get(session_id, -1e18) < SETTLE_S

    def _heard(self, rig: str, now: float) -> None:
        """The rig spoke (an accepted status or frame): it is alive (server.bridge.presence)."""
        self.presence.heard(rig, now)
        self._live(rig).online = True

    def _on_status(self, rig: str, status: Status) -> None:
        now = time.monotonic()
        live = self._live(rig)
        previous = live.status
        restarted = previous is not None and status.seq < previous.seq
        clock = self._clocks.get(rig)
        if clock is not None and clock.ahead(status.seq, now):
            self._refused(rig, "seq-ahead", f"status at seq {status.seq}")
            return
        # The clock only moves forward: a restarted controller, counting from 0 again, is
        # below it (never refused); a forged status going back cannot shut the real rig out.
        if clock is None:
            clock = self._clocks[rig] = SequenceClock(status.seq, now)
        clock.rate_hz = status.loop.rate_hz
        clock.saw(status.seq, now)
        live.status = status
        live.last_status = now
        self._heard(rig, now)
        if not self.stores:
            return  # the live views' status; the ingest follows sessions and rigs' rows
        if status.state == "running" and status.session_id:
            self._ran[status.session_id] = now
            self._ran.move_to_end(status.session_id)
            while len(self._ran) > 1000:
                self._ran.popitem(last=False)
        if rig in self._orphans:
            self._rig_back(rig, status)
        view = RigView(status.session_id, status.state, status.seq)
        self._reconcile(rig, status, now)
        for sid, outcome in self.tracker.status(rig, view, self._unsettled):
            self._carry_out(rig, sid, outcome, status)
        for track in list(self.tracks.values()):
            if track.rig_id != rig or track.ended:
                continue
            if self._unsettled(track.session_id):
                continue  # a status that runs it came just now: this one is not believed yet
            if status.session_id == track.session_id:
                if status.state in ("stopped", "estop") and track.stop_seq is None:
                    # The rig stopped on its own and its event and flagged samples have not
                    # arrived (lost link): the status says why; the samples up to now are
                    # fetched, and the first flagged one ends the session.
                    self._status_stop(track, status)
                continue
            if track.max_seen < 0:
                continue
            if restarted or status.seq < track.max_seen:
                # A new controller process, without the session: its journal (reloaded at
                # start) still holds the rest of the session.
                track.end_state = SessionState.ABORTED.value
                track.end_reason = f"rig {rig} came back without the session (controller restart)"
                self.gaps.replay(track, (track.max_seen + 1, track.max_seen + 10_000_000))
                track.last_seq = -1
            elif status.seq > track.max_seen:
                # The rig closed the session while we were not listening: fetch its tail,
                # then the session ends at the last sample the rig still has.
                self.gaps.replay(track, (track.max_seen + 1, status.seq))
                track.last_seq = -1
        if now - live.last_status_write >= 1.0:
            live.last_status_write = now
            with self.db.writer() as db:
                row = db.get(Rig, rig) or Rig(id=rig)
                row.last_seen, row.online, row.state = utcnow(), True, status.state
                row.health = status.loop.model_dump() | {
                    "seq": status.seq,
                    "stop_reason": status.stop_reason,
                    # What the rig is, kept for when it is not heard (a session's replay
                    # after a restart draws its gantry or arm: server.viewer.router).
                    "geometry": {
                        "kinematics": status.kinematics,
                        "workspace": list(status.workspace) if status.workspace else None,
                        "arm": list(status.arm) if status.arm else None,
                    },
                }
                db.add(row)
                db.commit()

    def _status_stop(self, track: SessionTrack, status: Status) -> None:
        now = time.monotonic()
        due = now - track.tail_asked > 3.0 and now >= track.retry_at and not track.inflight
        if due and track.max_seen + 1 <= status.seq:
            track.tail_asked = now
            self.gaps.replay(track, (track.max_seen + 1, status.seq))
        with self.db.writer() as db:
            row = db.get(TherapySession, track.session_id)
            if row is not None and row.state == SessionState.RUNNING.value:
                state, why = _stop_outcome(status.stop_reason or status.state)
                self._end(db, row, state, why)
            db.commit()

    def _reconcile(self, rig: str, status: Status, now: float) -> None:
        """A status that runs a session the server may have ended (a stop that no rig
        answered, a server that was told otherwise): checked against the session's record
        every :attr:`reconcile_s`; if the record says it ended, the tracker disputes it."""
        sid = status.session_id
        if status.state != "running" or not sid or self.reconcile_s is None:
            return
        if self.tracker.phase(sid) in (Phase.ENDED, Phase.DISPUTED):
            return
        if now - self._checked.get(sid, -1e18) < self.reconcile_s:
            return
        self._checked[sid] = now
        while len(self._checked) > 1000:
            self._checked.pop(next(iter(self._checked)))
        with self.db.sessions() as db:
            row = db.get(TherapySession, sid)
            ended = (
                row is not None
                and row.rig_id == rig
                and row.state not in (SessionState.RUNNING.value, SessionState.CREATED.value)
            )
            last = row.last_seq if row is not None else None
        if ended:
            self.tracker.follow(sid, rig, Phase.ENDED, end_seq=last)
            self.tracker.ended(sid, last)

    def _carry_out(self, rig: str, sid: str, outcome: Outcome, status: Status | None) -> None:
        """Do what the tracker decided about held claims or a dispute."""
        if outcome.action is Action.STOP_RIG:
            self._stop_disputed(rig, sid, status)
            return
        for claim in outcome.claims:
            what, payload = claim.payload
            if outcome.action is Action.APPLY:
                if what == "event":
                    self._apply_event(rig, payload)
                else:
                    track = self.tracks.get(sid)
                    if track is not None:
                        mine = status is not None and status.session_id == sid
                        why = status.stop_reason if status is not None and mine else ""
                        self._close_stopped(track, why or "the rig stopped")
            elif outcome.action is Action.REFUSE_CONTRADICTED:
                if what == "event":
                    self._refused(
                        rig, "event-contradicts-status", f"{payload.kind} at seq {payload.seq}"
                    )
                else:
                    self._refused(rig, "event-contradicts-status", f"stop flag at seq {claim.seq}")
                    track = self.tracks.get(sid)
                    if track is not None and track.stop_seq == claim.seq:
                        track.reason_pending = False
                        track.stop_seq = None
                        if track.last_seq == claim.seq:
                            track.last_seq = None

    def _stop_disputed(self, rig: str, sid: str, status: Status | None) -> None:
        """The rig runs a session the server has ended: stop the rig (on a short thread, the
        worker never waits on a rig) and tell the therapist in the session's record."""
        now = time.monotonic()
        if now - self._stopping.get(sid, -1e18) < 3.0:
            return  # asked already; asked again if the rig still runs it 3 s later
        first = sid not in self._stopping
        self._stopping[sid] = now
        seq = status.seq if status is not None else -1

        def run() -> None:
            try:
                ack: CommandAck | None = self.command(rig, "stop", sid)
                error = ""
            except Exception as exc:  # no answer: said in the record, asked again later
                ack, error = None, str(exc)[:200]
            self._queue.put(("disputed", rig, (sid, seq, first, ack, error)))

        threading.Thread(target=run, daemon=True, name="bridge-dispute").start()

    def _on_disputed(
        self, rig: str, sid: str, seq: int, first: bool, ack: CommandAck | None, error: str
    ) -> None:
        """The answer to a dispute's stop, recorded in words in the session's record."""
        stopped = ack is not None and ack.accepted
        if not first and stopped:
            return
        with self.db.writer() as db:
            row = db.get(TherapySession, sid)
            if row is None:
                db.commit()
                return
            ended = f"{row.state}" + (f" ({row.reason})" if row.reason else "")
            words = (
                f"Rig {rig} was still running this session after the server had recorded it "
                f"as {ended}. "
            )
            if stopped:
                words += "The server stopped the rig."
            else:
                why = error or (ack.reason if ack is not None else "")
                words += (
                    f"The server asked the rig to stop; it did not confirm ({why}). "
                    "Use the emergency stop."
                )
            t = 0.0
            live = self.live.get(rig)
            if live is not None and live.status is not None:
                t = live.status.t
            db.add(
                SessionEvent(
                    session_id=sid,
                    rig_id=rig,
                    kind="server_notice",
                    seq=seq,
                    t=t,
                    detail=words[:500],
                    snapshot={"accepted": stopped, "state": ack.state if ack else ""},
                )
            )
            record(
                db,
                None,
                "rig_stopped_by_server",
                entity="session",
                entity_id=sid,
                new={"rig_id": rig, "accepted": stopped, "by": "bridge"},
                reason=words[:500],
            )
            db.commit()
        log.warning("session %s: %s", sid, words)

    def _on_command_ack(self, rig: str, ack: CommandAck) -> None:
        with self._lock:
            issued = self._issued.get(ack.command_id)
        if issued is None and self.peers:  # sent by an API process (server.bridge.requests)
            issued = self.requests.command_rig(ack.command_id)
        if issued != rig:  # not an answer to a command this server sent this rig
            self._refused(rig, "unknown-ack", f"{ack.kind} ack {ack.command_id[:16]!r}")
            return
        if ack.kind in ("stop", "estop") and ack.accepted and ack.session_id:
            track = self.tracks.get(ack.session_id)
            if track is not None and ack.last_seq is not None and ack.last_seq >= 0:
                if ack.kind == "stop" and not track.ended:
                    track.last_seq = ack.last_seq
                elif ack.kind == "estop":
                    track.end_at(ack.last_seq + 1)  # the first sample under the estop

    def _on_event(self, rig: str, event: Event) -> None:
        """An event of the rig: checked against its sequence; one that ends or stops a
        session the tracker follows is a claim the rig's status must confirm first
        (:mod:`server.bridge.tracker`); a ``config_applied`` must answer a request this
        server sent (:meth:`_config_violation`)."""
        clock = self._clocks.get(rig)
        ahead = clock is not None and clock.ahead(event.seq, time.monotonic())
        if event.kind in guard.STATE_EVENTS and event.session_id:
            live = self.live.get(rig)
            status = live.status if live is not None else None
            view = RigView(status.session_id, status.state, status.seq) if status else None
            outcome = self.tracker.claim(
                rig,
                event.session_id,
                Claim(event.seq, ("event", event)),
                ahead,
                view,
                self._unsettled(event.session_id),
            )
            if outcome.action is not Action.NONE:
                if outcome.action is Action.REFUSE_FOREIGN:
                    self.counters.unknown_session += 1
                    self._refused(rig, "unknown-session", f"{event.kind} of another rig's session")
                elif outcome.action is Action.REFUSE_AHEAD:
                    self._refused(rig, "seq-ahead", f"{event.kind} at seq {event.seq}")
                elif outcome.action is not Action.HOLD:
                    self._carry_out(rig, event.session_id, outcome, status)
                return
        if ahead:
            self._refused(rig, "seq-ahead", f"{event.kind} at seq {event.seq}")
            return
        self._apply_event(rig, event)

    def _config_violation(self, rig: str, event: Event) -> tuple[str, ConfigRecord | None]:
        """Why a ``config_applied`` is not the rig's answer to a request of this server
        (``""`` if it is) and the server's record of that request: its id must be one the
        server sent this rig, the parameters valid for the law and the ones asked for."""
        words = event.detail.split()
        rid = words[1].rstrip(":") if len(words) > 1 and words[0] == "request" else ""
        with self._lock:
            asked = self._requests.pop(rid, None)
        if asked is None and self.peers and rid:  # sent by an API process
            row = self.requests.take_config(rid)
            if row is not None:
                asked = ConfigRecord(row.rig_id, row.user, row.reason, row.changes)
        if asked is None or asked.rig_id != rig:
            return "config-unknown-request", None
        params = event.snapshot.get("params")
        if not isinstance(params, dict) or _law_problem(params):
            return "config-invalid", asked
        for name, value in asked.changes.items():
            got = params.get(name)
            same = got == value or (
                isinstance(got, int | float)
                and isinstance(value, int | float)
                and abs(float(got) - float(value)) <= 1e-9 * max(1.0, abs(float(value)))
            )
            if not same:
                return "config-mismatch", asked
        return "", asked

    def _apply_event(self, rig: str, event: Event, held_until: float | None = None) -> None:
        asked: ConfigRecord | None = None
        if event.kind == "config_applied":
            violation, asked = self._config_violation(rig, event)
            now = time.monotonic()
            if violation == "config-unknown-request" and self.peers:
                # Sent by an API process whose record may not be committed yet (it commits
                # with the request that sent it): looked up again for a few seconds.
                until = now + REQUEST_WAIT_S if held_until is None else held_until
                if now < until:
                    self._awaiting.append((until, rig, event))
                    return
            if violation:
                self._refused(rig, violation, f"{event.detail[:40]!r} at seq {event.seq}")
                return
            # The user is the server's record of the request, never what the rig says.
            snapshot = {k: v for k, v in event.snapshot.items() if k != "user"}
            event = event.model_copy(update={"snapshot": snapshot | {"user": asked.user}})  # type: ignore[union-attr]
        offer = event.kind == "session_ended" and bool(event.snapshot.get("journal"))
        with self.db.writer() as db:
            session = db.get(TherapySession, event.session_id) if event.session_id else None
            if session is not None and session.rig_id != rig:
                session = None
            running = session is not None and session.state == SessionState.RUNNING.value
            if offer and session is not None and not running:
                # A restarted controller offers the journal of a session the server has
                # closed already: what it holds is no longer needed once the session is
                # finalised, so the rig may drop it.
                if session.metrics is not None:
                    self._ack_journal(rig, session.id, event.snapshot.get("last_seq"))
                db.commit()
                return
            db.add(
                SessionEvent(
                    session_id=session.id if session else None,
                    rig_id=rig,
                    kind=event.kind,
                    seq=event.seq,
                    t=event.t,
                    detail=event.detail[:500],
                    snapshot=event.snapshot,
                )
            )
            if event.kind == "fault":
                _metric_loop_fault(rig, event.detail)
            if session is not None:
                self._session_event(db, session, event, running, offer, asked)
            db.commit()

    def _session_event(
        self,
        db: Session,
        session: TherapySession,
        event: Event,
        running: bool,
        offer: bool,
        asked: ConfigRecord | None = None,
    ) -> None:
        track = self.tracks.get(session.id)
        if event.kind == "session_started" and track is not None:
            first = event.snapshot.get("first_seq")
            if isinstance(first, int):
                track.first_seq = first
                session.first_seq = first
        if event.kind == "config_applied" and running and asked is not None:
            params = event.snapshot.get("params")
            if isinstance(params, dict):
                service.apply_param_change(
                    db,
                    session,
                    seq=event.seq,
                    t=event.t,
                    params=params,
                    user=asked.user,
                    reason=asked.reason,
                )
        if event.kind in ("safety_stop", "emergency_stop", "fault") and running:
            state, why = _stop_outcome(event.detail, event.kind)
            self._end(db, session, state, why, last_seq=event.seq)
        if event.kind == "session_ended":
            last = event.snapshot.get("last_seq")
            last = last if isinstance(last, int) else None
            if track is not None and last is not None:
                track.end_at(last)
            if running:
                if offer:
                    state, why = SessionState.ABORTED, "the controller restarted during the session"
                else:
                    state = SessionState(_final_state(event.detail, session.reason))
                    why = session.reason or event.detail[:500]
                self._end(db, session, state, why, last_seq=last)

    def _ack_journal(self, rig: str, session_id: str, last: Any) -> None:
        if isinstance(last, int) and last >= 0:
            self.bus.stored(rig, session_id, last)

    # ------------------------------------------------------------------ ends of sessions

    def _end(
        self,
        db: Session,
        row: TherapySession,
        state: SessionState,
        reason: str,
        *,
        last_seq: int | None = None,
    ) -> None:
        """Close a running session on the server's side and audit it (the rig's reason)."""
        track = self.tracks.get(row.id)
        self.tracker.ended(
            row.id,
            last_seq if last_seq is not None else (track.max_seen if track is not None else None),
        )
        if last_seq is not None and track is not None:
            track.end_at(last_seq)
        earlier = last_seq is not None and (
            row.last_seq is None or row.last_seq < 0 or last_seq < row.last_seq
        )
        if earlier and row.metrics is None and last_seq is not None and last_seq >= 0:
            row.last_seq = last_seq  # an earlier end learnt later (a replayed stop)
        if service.close_on_server(row, state, reason):
            action = "session_aborted" if state is SessionState.ABORTED else "session_ended"
            record(db, None, action, entity="session", entity_id=row.id,
                   new={"state": row.state, "rig_id": row.rig_id, "last_seq": last_seq,
                        "by": "bridge"},
                   reason=reason)  # fmt: skip
            self.counters.sessions_closed += 1

    def _close_away(self, track: SessionTrack) -> None:
        """The rig no longer has the session (it ended while the server was away, or the
        controller restarted): it ends at the last sample received."""
        with self.db.writer() as db:
            row = db.get(TherapySession, track.session_id)
            if row is not None:
                state = SessionState(track.end_state or SessionState.STOPPED.value)
                reason = track.end_reason or "ended while the server was away"
                self._end(db, row, state, reason, last_seq=track.last_seq)
            db.commit()

    def _rig_stopped(self, track: SessionTrack) -> None:
        """A sample flagged stopped or emergency-stopped: the rig stopped the session on its
        own at ``track.stop_seq``. Its event usually came first and gave the reason; if that
        event was lost, the rig's status gives it."""
        live = self.live.get(track.rig_id)
        status = live.status if live is not None else None
        view = RigView(status.session_id, status.state, status.seq) if status else None
        seq = track.stop_seq if track.stop_seq is not None else track.max_seen
        claim = Claim(seq, ("samples", seq))
        unsettled = self._unsettled(track.session_id)
        outcome = self.tracker.claim(track.rig_id, track.session_id, claim, False, view, unsettled)
        if outcome.action is Action.NONE:  # not followed (cannot happen): as before
            outcome = Outcome(Action.APPLY, [Claim(seq, ("samples", seq))])
        if outcome.action is Action.HOLD:  # the next status of the rig says (and why)
            track.reason_pending = True
            return
        self._carry_out(track.rig_id, track.session_id, outcome, status)

    def _close_stopped(self, track: SessionTrack, reason: str) -> None:
        track.reason_pending = False
        with self.db.writer() as db:
            row = db.get(TherapySession, track.session_id)
            if row is not None:
                state, why = _stop_outcome(reason)
                self._end(db, row, state, why, last_seq=track.stop_seq)
            db.commit()

    # ------------------------------------------------------------------ persistence

    def _housekeeping(self, now: float) -> None:
        self._recall_requests()
        self._settle_claims()
        self._mark_silent_rigs(now)
        self._expire_lost_rigs(now)
        if self._deferred or self.storage_error:
            if now < self.writer.retry_at:
                return
            self.counters.storage_retries += 1
            _metric_storage_retry("message" if self._deferred else "telemetry")
            while self._deferred:
                try:
                    self._handle(*self._deferred[0])
                except SQLAlchemyError as exc:
                    self.writer.failed("message", exc)
                    return
                except Exception:
                    log.exception("bridge failed on a deferred %s", self._deferred[0][0])
                self._deferred.popleft()
        try:
            self.writer.flush(list(self.tracks.values()))
        except SQLAlchemyError as exc:
            self.writer.failed("telemetry", exc)
            return
        for track in list(self.tracks.values()):
            self.gaps.fill(track, now)
        self.writer.recovered()
        wait = self.settings.rig_journal_wait_s
        for track in list(self.tracks.values()):
            resolved = track.ended and track.last_seq is not None and track.last_seq >= 0
            if not resolved:
                continue
            if track.resolved_since is None:
                track.resolved_since = now
            # Complete, or what is still missing is gone: the rig answered that it no
            # longer holds it, or the rig has been away for longer than rig_journal_wait_s. It is
            # counted as missing (from what is actually stored) and audited.
            given_up = (
                track.inflight == 0
                and not track.pending
                and (not track.wanted() or self._away_for(track.rig_id, now) > wait)
            )
            if track.complete() or given_up:
                try:
                    self._finalise(track)
                except SQLAlchemyError as exc:
                    self.writer.failed("session", exc)
                    return
        _metric_backlog(sum(t.pending_count() for t in self.tracks.values()))

    def _recall_requests(self) -> None:
        """``config_applied`` events held for the record of their request (peers only)."""
        waiting, self._awaiting = self._awaiting, []
        for until, rig, event in waiting:
            self._apply_event(rig, event, held_until=until)

    def _settle_claims(self) -> None:
        """A claim held while a status that ran the session was too recent is decided by
        the rig's newest status once that has settled (the rig may have gone quiet after
        ending the session)."""
        for rig in self.tracker.claimed_rigs():
            live = self.live.get(rig)
            status = live.status if live is not None else None
            if status is None or status.state == "running":
                continue
            view = RigView(status.session_id, status.state, status.seq)
            for sid, outcome in self.tracker.status(rig, view, self._unsettled):
                if outcome.action is not Action.STOP_RIG:
                    self._carry_out(rig, sid, outcome, status)

    def _expire_lost_rigs(self, now: float) -> None:
        """A rig silent (no status, no telemetry) for longer than the grace period: its
        running sessions end, ``aborted``, at the last sample received. A liveliness token
        keeps nothing running (server.bridge.presence)."""
        grace = self.presence.grace_s
        lost = [
            t for t in self.tracks.values() if not t.ended and self.presence.lost(t.rig_id, now)
        ]
        if not lost:
            return
        with self.db.writer() as db:
            for track in lost:
                rig = track.rig_id
                self.tracker.lost(track.session_id)
                row = db.get(TherapySession, track.session_id)
                track.last_seq = track.max_seen
                if row is not None:
                    silent = self.presence.silent_for(rig, now)
                    why = (
                        f"lost contact with rig {rig} for more than {grace:g} s "
                        f"(no status or telemetry for {silent:.0f} s)"
                    )
                    self._end(db, row, SessionState.ABORTED, why, last_seq=track.max_seen)
                    self._orphans.setdefault(rig, set()).add(row.id)
            db.commit()

    def _rig_back(self, rig: str, status: Status) -> None:
        """A rig whose sessions were aborted for lost contact answers again. A session it
        still runs is resumed (it never stopped: the outage comes back by replay); one it
        stopped or no longer has is reopened to fetch the rest from its journal, and ends
        ``aborted`` at its real end. Both are audited."""
        for session_id in sorted(self._orphans.pop(rig, set())):
            if session_id in self.tracks:
                self.tracks.pop(session_id)
            with self.db.writer() as db:
                row = db.get(TherapySession, session_id)
                if row is None or row.state != SessionState.ABORTED.value:
                    db.commit()
                    continue
                track = _stored_track(db, row)
                still = status.session_id == row.id and status.state == "running"
                row.metrics, row.last_seq = None, None
                if still:
                    track.last_seq = None  # recording goes on; the outage is a gap to fill
                    self.tracker.follow(row.id, rig, Phase.RUNNING)
                    row.state, row.ended_at = SessionState.RUNNING.value, None
                    row.reason = ""
                    action, why = "session_resumed", f"rig {rig} is back and still runs it"
                else:
                    track.last_seq = -1
                    track.end_state = SessionState.ABORTED.value
                    track.end_reason = f"{row.reason}; the rest came back from the rig's journal"
                    action, why = "session_reopened", f"rig {rig} is back: fetching the rest"
                record(db, None, action, entity="session", entity_id=row.id,
                       new={"state": row.state, "rig_id": rig, "by": "bridge"},
                       reason=why)  # fmt: skip
                db.commit()
            self.tracks[session_id] = track
            if not still:
                self.gaps.replay(track, (track.max_seen + 1, track.max_seen + 10_000_000))

    def _mark_silent_rigs(self, now: float) -> None:
        """A rig neither status nor telemetry came from for ``rig_offline_s`` is offline."""
        silent = [
            rig
            for rig, live in self.live.items()
            if live.online and not self.presence.online(rig, now)
        ]
        if not silent:
            return
        if not self.stores:  # the ingest writes the rigs' rows
            for rig in silent:
                self.live[rig].online = False
            return
        with self.db.writer() as db:
            for rig in silent:
                self.live[rig].online = False
                row = db.get(Rig, rig)
                if row is not None:
                    row.online = False
            db.commit()

    def _away_for(self, rig: str, now: float) -> float:
        """s the rig has been silent (never heard: since the bridge started)."""
        return self.presence.silent_for(rig, now)

    def _finalise(self, track: SessionTrack) -> None:
        from server.sessions.service import finalise_session

        self.writer.flush([track], force=True)
        if track.reason_pending:
            self._close_stopped(track, "the rig stopped (it gave no reason)")
        with self.db.writer() as db:
            row = db.get(TherapySession, track.session_id)
            if row is not None and track.last_seq is not None and track.last_seq >= 0:
                row.last_seq = track.last_seq
                # Samples stored before the end was known (a stop learnt from a replay)
                # are not part of the session.
                db.execute(
                    delete(TelemetryChunk).where(
                        TelemetryChunk.session_id == row.id,
                        TelemetryChunk.first_seq > track.last_seq,
                    )
                )
            finalise_session(db, track.session_id, missing=track.missing())
            self.tracker.ended(track.session_id, track.last_seq)
            self._audit_loss(db, track)
            db.commit()
        if track.last_seq is not None:
            # Everything of the session the server keeps is stored: the rig may drop its
            # journal, also the idle samples it recorded after a stop.
            self.bus.stored(track.rig_id, track.session_id, max(track.last_seq, track.max_seen, 0))
        self.tracks.pop(track.session_id, None)

    def _audit_loss(self, db: Session, track: SessionTrack) -> None:
        """A session finalised with samples missing says so in the audit trail: how many,
        where, and why they could not be fetched."""
        row = db.get(TherapySession, track.session_id)
        missing = int((row.metrics or {}).get("missing_samples", 0)) if row is not None else 0
        if row is None or missing <= 0:
            return
        if track.wanted():
            away = self._away_for(track.rig_id, time.monotonic())
            why = f"rig {track.rig_id} away for {away:.0f} s: {missing} samples not fetched"
        else:
            why = f"rig {track.rig_id} no longer holds {missing} samples of the session"
        record(db, None, "session_incomplete", entity="session", entity_id=row.id,
               new={"missing_samples": missing, "ranges": [list(g) for g in track.missing()[:20]],
                    "rig_id": track.rig_id, "by": "bridge"},
               reason=why)  # fmt: skip
        log.error("session %s finalised with samples missing: %s", row.id, why)

    # ------------------------------------------------------------------ monitoring

    def ingest_lag(self) -> float:
        """Age (s) of the oldest sample received but not yet stored."""
        now = time.monotonic()
        ages = [now - t.pending_since for t in self.tracks.values() if t.pending_since]
        return max(ages, default=0.0)

    def collector(self) -> BridgeCollector:
        """This bridge's figures for ``/metrics`` (server.ops.metrics)."""
        return BridgeCollector(self)


def _stored_track(db: Session, row: TherapySession) -> SessionTrack:
    """A session's ingest state rebuilt from what the database holds of it."""
    track = SessionTrack(row.id, row.rig_id, first_seq=row.first_seq, last_seq=row.last_seq)
    chunks = db.execute(
        select(TelemetryChunk.first_seq, TelemetryChunk.last_seq).where(
            TelemetryChunk.session_id == row.id
        )
    ).all()
    for a, b in chunks:
        track.mark_stored(int(a), int(b))
    track.max_seen = max((b for _, b in track.stored), default=-1)
    return track


def _final_state(detail: str, reason: str) -> str:
    if detail == "completed":
        return SessionState.COMPLETED.value
    if reason.startswith(("emergency_stop", "fault")) or "emergency" in detail:
        return SessionState.ABORTED.value
    if detail.startswith("reset after"):
        return SessionState.ABORTED.value
    return SessionState.STOPPED.value


def _stop_outcome(detail: str, kind: str = "") -> tuple[SessionState, str]:
    """How a stop the rig made ends its session: a safety stop (the patient's movement)
    ``stopped``, anything else (fault, emergency stop, lost link) ``aborted``."""
    if kind == "emergency_stop" or "emergency" in detail:
        return SessionState.ABORTED, f"emergency_stop: {detail}"[:500]
    if any(detail.startswith(s) for s in SAFETY_STOPS) and kind in ("", "safety_stop"):
        return SessionState.STOPPED, f"safety_stop: {detail}"[:500]
    return SessionState.ABORTED, f"{kind or 'fault'}: {detail}"[:500]


def _metrics() -> Any:
    try:
        from server.ops import metrics
    except ImportError:  # pragma: no cover - the metrics module is optional
        return None
    return metrics


def _metric_violation(rig: str, kind: str) -> None:
    m = _metrics()
    if m is not None and hasattr(m, "protocol_violation"):
        m.protocol_violation(rig, kind)


def _metric_loop_fault(rig: str, fault: str) -> None:
    m = _metrics()
    if m is not None and hasattr(m, "loop_fault"):
        m.loop_fault(rig, fault)


def _metric_storage_failure(what: str) -> None:
    m = _metrics()
    if m is not None and hasattr(m, "STORAGE_FAILURES"):
        m.STORAGE_FAILURES.labels(what=what).inc()


def _metric_storage_retry(what: str) -> None:
    m = _metrics()
    if m is not None and hasattr(m, "STORAGE_RETRIES"):
        m.STORAGE_RETRIES.labels(what=what).inc()


def _metric_backlog(samples: int) -> None:
    m = _metrics()
    if m is not None and hasattr(m, "BRIDGE_QUEUE_BACKLOG"):
        m.BRIDGE_QUEUE_BACKLOG.set(samples)


def _law_problem(params: dict[str, Any]) -> str:
    """Why ``params`` (a rig's parameters in force) are not a valid ``LawParams``, or ``""``."""
    from controller.law import LawParams

    known = {
        k: v for k, v in params.items() if k in LawParams.__dataclass_fields__ and k != "_derived"
    }
    try:
        LawParams(**known)
    except (TypeError, ValueError) as exc:
        return str(exc)[:200]
    return ""
