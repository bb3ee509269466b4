"""The chunk writer: a session's pending samples written as chunks, several sessions per
short transaction, acknowledged to the rig (``StoredAck``) only once committed; and the
retries of a database that refuses writes (exponential backoff; while it fails,
:attr:`ChunkWriter.storage_error` says why and ``/readyz`` answers 503).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Insert, Table, bindparam, func, insert, update
from sqlalchemy.dialects import postgresql, sqlite

from server.bridge.bus import BusAdapter
from server.bridge.ingest import SessionTrack
from server.db import Database
from server.sessions.models import TelemetryChunk, TherapySession
from server.sessions.store import CODEC, encode_chunk, summarise
from server.settings import Settings

log = logging.getLogger("rehab.bridge")
BACKOFF_MIN_S, BACKOFF_MAX_S = 0.2, 5.0  # retry delays of failed database writes
MAX_PENDING_SAMPLES = 600_000  # per session in memory (10 min at 1 kHz); the rest by replay
FLUSH_MAX_SAMPLES = 20_000  # per transaction (a replayed outage is written in several)
_CHUNKS = cast(Table, TelemetryChunk.__table__)
_SESSIONS = cast(Table, TherapySession.__table__)


class ChunkWriter:
    """Writes what is due of the bridge's sessions; keeps the retry state."""

    def __init__(
        self,
        settings: Settings,
        db: Database,
        bus: BusAdapter,
        counters: Any,
        refused: Callable[[str, str, str], None],
        on_failure: Callable[[str], None],
    ) -> None:
        self.settings = settings
        self.db = db
        self.bus = bus
        self.counters = counters
        self.refused = refused  # (rig, kind, what): a protocol violation
        self.on_failure = on_failure  # (what): counted on /metrics
        self.storage_error = ""  # why database writes fail now; "" when they succeed
        self.backoff = 0.0
        self.retry_at = 0.0
        self._insert = _idempotent_insert(db)

    def failed(self, what: str, exc: BaseException) -> None:
        """A write of ``what`` (telemetry, message, session) failed: retry with backoff."""
        self.counters.storage_failures += 1
        self.on_failure(what)
        first = not self.storage_error
        self.storage_error = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
        self.backoff = min(BACKOFF_MAX_S, max(BACKOFF_MIN_S, self.backoff * 2.0))
        self.retry_at = time.monotonic() + self.backoff
        if first:
            log.error("database write failed (%s); retrying with backoff", self.storage_error)

    def recovered(self) -> None:
        if self.storage_error:
            log.warning("database writes succeed again after: %s", self.storage_error)
        self.storage_error, self.backoff = "", 0.0

    def flush(self, tracks: list[SessionTrack], *, force: bool = False) -> None:
        """Write what is due of these sessions (all of it with ``force``; else a session's
        pending samples once they fill a chunk or are 0.5 s old; a session that has ended
        always) in short transactions of up to :data:`FLUSH_MAX_SAMPLES` samples, several
        sessions' chunks each. Only once a transaction is committed are its samples marked
        stored and acknowledged to the rig; a failure leaves them pending (the caller
        retries with backoff) and raises."""
        size = self.settings.ingest_chunk_samples
        now = time.monotonic()
        batch: list[tuple[SessionTrack, list[NDArray[np.void]]]] = []
        total = 0
        for track in tracks:
            age = now - track.pending_since if track.pending_since else 0.0
            due = force or track.ended or track.pending_count() >= size or age >= 0.5
            if not track.pending or not (due or self.storage_error):
                continue
            conflicts = track.conflicts
            chunks = track.peek_chunks(size, MAX_PENDING_SAMPLES)
            if track.conflicts > conflicts:  # a second, different copy of a sample: dropped
                self.refused(
                    track.rig_id,
                    "seq-conflict",
                    f"{track.conflicts - conflicts} samples of {track.session_id} "
                    "came twice, differently (the first copy is kept)",
                )
            kept = 0
            for n, chunk in enumerate(chunks):
                if kept + int(chunk.size) > FLUSH_MAX_SAMPLES and n > 0:
                    chunks = chunks[:n]  # the rest at the next flush
                    break
                kept += int(chunk.size)
            if not chunks:
                continue
            if batch and total + kept > FLUSH_MAX_SAMPLES:
                self._write(batch)
                batch, total = [], 0
            batch.append((track, chunks))
            total += kept
        if batch:
            self._write(batch)

    def _write(self, batch: list[tuple[SessionTrack, list[NDArray[np.void]]]]) -> None:
        """One transaction: the chunks of several sessions and each session's counts."""
        start = time.perf_counter()
        # Encoded before the write lock is taken: the transaction only inserts (one
        # executemany) and updates (another).
        rows: list[dict[str, Any]] = []
        counts: list[dict[str, Any]] = []
        for track, chunks in batch:
            for chunk in chunks:
                data, t0, t1 = encode_chunk(chunk)
                seq = chunk["seq"]
                rows.append(
                    {
                        "session_id": track.session_id,
                        "first_seq": int(seq[0]),
                        "last_seq": int(seq[-1]),
                        "n": int(chunk.size),
                        "t0": t0,
                        "t1": t1,
                        "codec": CODEC,
                        "data": data,
                        "summary": summarise(chunk),
                    }
                )
            counts.append(
                {
                    "sid": track.session_id,
                    "stored": track.stored_count() + sum(int(c.size) for c in chunks),
                    "gaps": track.gaps_filled,
                    "first": track.first_seq,
                }
            )
        with self.db.writer() as db:
            db.execute(self._insert, rows)
            db.execute(
                update(_SESSIONS)
                .where(_SESSIONS.c.id == bindparam("sid"))
                .values(
                    samples_stored=bindparam("stored"),
                    gaps_filled=bindparam("gaps"),
                    first_seq=func.coalesce(_SESSIONS.c.first_seq, bindparam("first")),
                ),
                counts,
            )
            db.commit()
        self.counters.db_write_seconds += time.perf_counter() - start
        self.counters.db_writes += 1
        for track, chunks in batch:
            written = sum(int(c.size) for c in chunks)
            track.commit(chunks)
            self.counters.chunks += len(chunks)
            self.counters.samples_stored += written
            upto = track.contiguous_upto()
            if upto is not None:
                self.bus.stored(track.rig_id, track.session_id, upto)


def _idempotent_insert(db: Database) -> Insert:
    """The chunks' insert that skips a chunk stored already (the same session and first
    sample: the unique index ``uq_telemetry_chunks_session_seq``), so writing a chunk twice
    stores it once; plain on other databases."""
    name = db.engine.dialect.name
    keys = ["session_id", "first_seq"]
    if name == "sqlite":
        return sqlite.insert(_CHUNKS).on_conflict_do_nothing(index_elements=keys)
    if name == "postgresql":
        return postgresql.insert(_CHUNKS).on_conflict_do_nothing(index_elements=keys)
    return insert(_CHUNKS)
