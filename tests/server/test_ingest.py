"""Ingest write path: several sessions' chunks per transaction (real bridge, real database,
no bus), nothing lost or doubled when a flush is cut into several transactions; the pending
buffer's fast path (frames in order) agrees with the general one (any order, repeats)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from pydantic import SecretStr
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

import server.bridge.writer as bridge_writer
from controller.protocol import TelemetryFrame
from controller.protocol.telemetry import SAMPLE_DTYPE
from server.bridge.ingest import SessionTrack, concat
from server.bridge.service import Bridge
from server.db import Database
from server.ingest_bench import seed_sessions
from server.sessions.models import TelemetryChunk, TherapySession
from server.sessions.service import load_samples
from server.sessions.store import CODEC, encode_chunk
from server.settings import Settings
from tests.server.conftest import SECRET, migrate
from tests.server.test_store import assert_within_half_a_step, recorded


def feed(bridge: Bridge, sessions: list[tuple[str, str]], samples: NDArray[np.void]) -> None:
    """``samples`` to every session as 50-sample frames, in the order a bus delivers them."""
    for lo in range(0, samples.size, 50):
        for rig, sid in sessions:
            part = samples[lo : lo + 50].copy()
            bridge._handle("telemetry", rig, TelemetryFrame(rig, sid, part))


def recording(
    database_url: str, rigs: int, n: int
) -> tuple[Database, list[tuple[str, str]], Bridge, NDArray[np.void]]:
    """A migrated database with ``rigs`` running sessions, a bridge (no bus) that has
    received ``n`` samples of each, not yet stored, and those samples."""
    migrate(database_url)
    db = Database(database_url)
    sessions = seed_sessions(db, rigs)
    bridge = Bridge(Settings(database_url=database_url, secret_key=SecretStr(SECRET)), db)
    s = recorded(n)
    s["seq"] = np.arange(s.size)
    feed(bridge, sessions, s)
    return db, sessions, bridge, s


@pytest.mark.parametrize("limit", [20_000, 700], ids=["one-transaction", "cut"])
def test_sessions_are_written_together_and_read_back_whole(
    database_url: str, monkeypatch: pytest.MonkeyPatch, limit: int
) -> None:
    monkeypatch.setattr(bridge_writer, "FLUSH_MAX_SAMPLES", limit)
    db, sessions, bridge, s = recording(database_url, 4, 2300)
    while any(t.pending for t in bridge.tracks.values()):
        bridge.writer.flush(list(bridge.tracks.values()), force=True)
    writes = bridge.counters.db_writes
    assert bridge.counters.samples_stored == 4 * s.size
    with db.sessions() as session:
        for _, sid in sessions:
            row = session.get(TherapySession, sid)
            assert row is not None and row.samples_stored == s.size and row.first_seq == 0
            assert_within_half_a_step(load_samples(session, sid), s)
        codecs = set(session.scalars(select(TelemetryChunk.codec)))
    db.engine.dispose()
    assert codecs == {CODEC}
    # 4 × 2300 samples in chunks of ≤ 1000: one transaction, or one per ≤ 700-sample cut.
    assert writes == 1 if limit == 20_000 else writes > 4


def test_a_failed_transaction_keeps_every_session_pending(
    database_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    db, _, bridge, s = recording(database_url, 3, 600)
    # The last session's chunk has no bytes: the database refuses the whole batch.
    calls = [0]

    def encode(chunk: NDArray[np.void]) -> tuple[bytes | None, float, float]:
        calls[0] += 1
        data, t0, t1 = encode_chunk(chunk)
        return (None if calls[0] == 3 else data), t0, t1

    monkeypatch.setattr(bridge_writer, "encode_chunk", encode)
    with pytest.raises(IntegrityError):
        bridge.writer.flush(list(bridge.tracks.values()), force=True)
    assert all(t.pending_count() == s.size and not t.stored for t in bridge.tracks.values())
    monkeypatch.undo()
    bridge.writer.flush(list(bridge.tracks.values()), force=True)
    with db.sessions() as session:
        assert session.scalars(select(TelemetryChunk.n)).all() == [600] * 3
    db.engine.dispose()


@settings(max_examples=80, deadline=None)
@given(
    frames=st.lists(st.tuples(st.integers(0, 400), st.integers(1, 60)), min_size=1, max_size=12),
    stored=st.lists(st.tuples(st.integers(0, 450), st.integers(0, 40)), max_size=3),
    first=st.one_of(st.none(), st.integers(0, 100)),
    last=st.one_of(st.none(), st.integers(-1, 500)),
)
def test_pending_chunks_are_the_sorted_unique_unstored_samples_of_the_span(
    frames: list[tuple[int, int]],
    stored: list[tuple[int, int]],
    first: int | None,
    last: int | None,
) -> None:
    track = SessionTrack("s", "r", first_seq=first, last_seq=last)
    for a, n in stored:
        track.mark_stored(a, a + n)
    for lo, n in frames:
        part = np.zeros(n, dtype=SAMPLE_DTYPE)
        part["seq"] = np.arange(lo, lo + n)
        part["t"] = lo  # which frame a sample came from: the first one received is kept
        track.add(part)
    first = frames[0][0] if first is None else first  # the first frame's, as add() takes it
    seen: dict[int, float] = {}
    for lo, n in frames:
        for q in range(lo, lo + n):
            seen.setdefault(q, float(lo))
    want = [
        q
        for q in sorted(seen)
        if not any(a <= q <= a + n for a, n in stored)
        and q >= first
        and (last is None or last < 0 or q <= last)
    ]
    chunks = track.peek_chunks(37)
    got = concat(chunks) if chunks else np.zeros(0, dtype=SAMPLE_DTYPE)
    assert got["seq"].tolist() == want
    assert got["t"].tolist() == [seen[q] for q in want]
    for c in chunks:
        assert c.size <= 37 and np.all(np.diff(c["seq"].astype(np.int64)) == 1)
    covered = {q for a, b in track.stored for q in range(a, b + 1)} | set(want)
    missing = {q for a, b in track.missing(settle=0) for q in range(a, b + 1)}
    assert not covered & missing
    track.commit(chunks)
    assert track.pending_count() == 0


def _violations(rig: str, kind: str) -> float:
    from server.ops.metrics import PROTOCOL_VIOLATIONS

    return float(PROTOCOL_VIOLATIONS.labels(rig=rig, kind=kind)._value.get())


def test_the_first_copy_of_a_sample_is_stored_and_a_different_second_one_is_counted(
    database_url: str,
) -> None:
    db, sessions, bridge, s = recording(database_url, 1, 500)
    rig, sid = sessions[0]
    before = _violations(rig, "seq-conflict")
    same = s[100:150].copy()  # a replayed copy: identical, no violation
    other = s[200:250].copy()
    other["f_h"] += 5.0  # a second copy that differs: refused, counted
    bridge._handle("telemetry", rig, TelemetryFrame(rig, sid, same))
    bridge._handle("telemetry", rig, TelemetryFrame(rig, sid, other))
    bridge.writer.flush(list(bridge.tracks.values()), force=True)
    assert _violations(rig, "seq-conflict") == before + 1
    assert bridge.tracks[sid].conflicts == 50
    with db.sessions() as session:
        assert_within_half_a_step(load_samples(session, sid), s)  # the first copies
    db.engine.dispose()


def test_the_bridge_figures_are_collected_at_each_scrape(database_url: str) -> None:
    from prometheus_client.parser import text_string_to_metric_families

    from server.ops.metrics import exposition

    db, _, bridge, s = recording(database_url, 2, 1000)

    def scrape() -> dict[str, float]:
        text = exposition(0.001, bridge).decode()
        return {
            sample.name: sample.value
            for family in text_string_to_metric_families(text)
            for sample in family.samples
            if not sample.labels
        }

    first = scrape()
    assert first["rehab_ingest_samples_total"] == 2 * s.size
    assert first["rehab_ingest_samples_stored_total"] == 0
    assert first["rehab_sessions_recording"] == 2
    bridge.writer.flush(list(bridge.tracks.values()), force=True)
    second = scrape()
    assert second["rehab_ingest_samples_stored_total"] == 2 * s.size
    assert second["rehab_ingest_chunks_total"] >= 2
    assert second["rehab_db_latency_seconds"] == 0.001
    db.engine.dispose()


def test_a_different_copy_of_a_stored_sample_is_counted_and_changes_nothing(
    database_url: str,
) -> None:
    db, sessions, bridge, s = recording(database_url, 1, 500)
    rig, sid = sessions[0]
    bridge.writer.flush(list(bridge.tracks.values()), force=True)  # all 500 stored
    before = _violations(rig, "seq-conflict")
    late = s[300:350].copy()
    late["x"] += 0.5  # arrives after the first copy was stored, and differs
    again = s[400:450].copy()  # a replayed copy, identical: not a violation
    bridge._handle("telemetry", rig, TelemetryFrame(rig, sid, late))
    bridge._handle("telemetry", rig, TelemetryFrame(rig, sid, again))
    bridge.writer.flush(list(bridge.tracks.values()), force=True)
    assert bridge.tracks[sid].conflicts == 50
    assert _violations(rig, "seq-conflict") == before + 1
    with db.sessions() as session:
        assert_within_half_a_step(load_samples(session, sid), s)
    db.engine.dispose()
