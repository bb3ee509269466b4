"""Sessions: creation from a patient's effective parameters, reading the stored telemetry,
and the metrics computed when a session ends. No I/O besides the caller's DB session."""

from __future__ import annotations

import threading
import uuid
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from datetime import UTC, tzinfo
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.protocol import Exercise
from controller.protocol.ranges import Interval
from controller.protocol.telemetry import SAMPLE_DTYPE
from server.db import utcnow
from server.patients.models import Patient
from server.rigs.models import Rig
from server.sessions.models import (
    SessionEvent,
    SessionNote,
    SessionParamChange,
    SessionState,
    TelemetryChunk,
    TherapySession,
)
from server.sessions.store import SUMMARY_DTYPE, decode_chunk, read_summary


def create_session(
    db: Session,
    patient: Patient,
    rig_id: str,
    exercise: Exercise,
    params: dict[str, Any],
    user: str,
) -> TherapySession:
    if db.get(Rig, rig_id) is None:
        db.add(Rig(id=rig_id))
    session = TherapySession(
        id=str(uuid.uuid4()),
        patient_id=patient.id,
        rig_id=rig_id,
        exercise=exercise.model_dump(),
        params=params,
        state=SessionState.CREATED.value,
        created_by=user,
    )
    db.add(session)
    db.flush()
    return session


def load_samples(
    db: Session, session_id: str, first: int | None = None, last: int | None = None
) -> NDArray[np.void]:
    """Full-rate samples of a session (optionally ``first ≤ seq ≤ last``), in order."""
    query = select(TelemetryChunk).where(TelemetryChunk.session_id == session_id)
    if first is not None:
        query = query.where(TelemetryChunk.last_seq >= first)
    if last is not None:
        query = query.where(TelemetryChunk.first_seq <= last)
    parts = [
        decode_chunk(c.data, c.first_seq, c.n, c.t0)
        for c in db.scalars(query.order_by(TelemetryChunk.first_seq))
    ]
    if not parts:
        return np.zeros(0, dtype=SAMPLE_DTYPE)
    samples = np.concatenate(parts)
    keep = np.ones(samples.size, dtype=bool)
    if first is not None:
        keep &= samples["seq"] >= first
    if last is not None:
        keep &= samples["seq"] <= last
    return samples[keep]


def iter_chunks(db: Session, session_id: str) -> Iterator[NDArray[np.void]]:
    """Decoded chunks one at a time (constant memory for exports)."""
    query = (
        select(TelemetryChunk.id)
        .where(TelemetryChunk.session_id == session_id)
        .order_by(TelemetryChunk.first_seq)
    )
    for chunk_id in list(db.scalars(query)):
        c = db.get(TelemetryChunk, chunk_id)
        assert c is not None
        yield decode_chunk(c.data, c.first_seq, c.n, c.t0)
        db.expunge(c)


def series(db: Session, session_id: str, max_points: int = 2000) -> dict[str, list[Any]]:
    """Decimated plot series from the chunk summaries (50 Hz), at most ``max_points``."""
    data = summary_samples(db, session_id)
    if data.size > max_points:
        data = data[np.linspace(0, data.size - 1, max_points).round().astype(int)]
    error = np.hypot(*(data["x"] - data["x_des"]).T) if data.size else np.zeros(0)
    return {
        "seq": data["seq"].tolist(),
        "t": data["t"].round(4).tolist(),
        "x": data["x"].round(5).tolist(),
        "x_des": data["x_des"].round(5).tolist(),
        "error_m": error.round(5).tolist(),
        "f_h_N": np.hypot(*data["f_h"].T).round(3).tolist() if data.size else [],
        "f_allowed_N": np.hypot(*data["f_allowed"].T).round(3).tolist() if data.size else [],
        "region": data["region"].tolist(),
        "sector": data["sector"].tolist(),
        "k_p": data["k_p"].round(2).tolist(),
    }


#: Overviews kept in memory (encoded answers), newest used last: a finished session's
#: stored telemetry does not change, and a late replay changes the key.
OVERVIEW_CACHE_SIZE = 16
_overview_cache: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
_overview_lock = threading.Lock()
#: Sessions whose decoded summaries are kept (about 5 MB for 30 minutes at 50 Hz).
SUMMARY_CACHE_SIZE = 4
_summary_cache: OrderedDict[str, tuple[tuple[int, int, int], NDArray[np.void]]] = OrderedDict()


def _stored_key(db: Session, session_id: str) -> tuple[int, int, int]:
    """``(chunks, samples, newest seq)`` stored: changes whenever a chunk is added."""
    from sqlalchemy import func

    count, n, last = db.execute(
        select(
            func.count(TelemetryChunk.id),
            func.coalesce(func.sum(TelemetryChunk.n), 0),
            func.coalesce(func.max(TelemetryChunk.last_seq), -1),
        ).where(TelemetryChunk.session_id == session_id)
    ).one()
    return int(count), int(n), int(last)


def summary_samples(db: Session, session_id: str) -> NDArray[np.void]:
    """Every chunk summary of a session (one sample per 20 ms at 1 kHz), in order: the one
    reader of the stored 50 Hz summaries (the plots, the exports' summary CSV, what-if)."""
    rows = db.execute(
        select(TelemetryChunk.summary)
        .where(TelemetryChunk.session_id == session_id)
        .order_by(TelemetryChunk.first_seq)
    ).scalars()
    raw = b"".join(read_summary(s).tobytes() for s in rows)
    return np.frombuffer(raw, dtype=SUMMARY_DTYPE)


def envelope(
    t: NDArray[np.float64], columns: dict[str, NDArray[Any]], buckets: int
) -> dict[str, NDArray[Any]]:
    """Min/max decimation for a chart ``buckets`` pixels wide: per bucket of consecutive
    samples (at most ``buckets`` of equal length) two points, at its first and last time,
    holding each column's minimum and maximum in the order they occurred (a spike inside a
    bucket is kept)."""
    n = t.size
    if n <= 2 * buckets:
        return {"t": t, **columns}
    k = -(-n // buckets)  # samples per bucket
    m = -(-n // k)  # buckets
    pad = m * k - n
    first = np.arange(m) * k
    last = np.minimum(first + k - 1, n - 1)
    out: dict[str, NDArray[Any]] = {"t": np.stack([t[first], t[last]], axis=1).ravel()}
    for name, v in columns.items():
        rows = np.concatenate([v, np.repeat(v[-1:], pad)]).reshape(m, k)
        lo = first + rows.argmin(axis=1)
        hi = first + rows.argmax(axis=1)
        a, b = np.minimum(lo, hi), np.maximum(lo, hi)
        out[name] = np.stack([v[np.minimum(a, n - 1)], v[np.minimum(b, n - 1)]], axis=1).ravel()
    return out


def overview(
    db: Session, session_id: str, width: int, trace_points: int, radii: dict[str, float]
) -> bytes:
    """The review page's data in one JSON answer (see ``OverviewOut``): the charts' series
    min/max-decimated to ``width`` buckets, the hand's trace and desired path at most
    ``trace_points`` points (each point's band is the outermost one of the samples it
    stands for), from the 50 Hz summaries; cached per stored state."""
    import json

    stored = _stored_key(db, session_id)
    key = (session_id, width, trace_points, tuple(sorted(radii.items())), *stored)
    with _overview_lock:
        hit = _overview_cache.get(key)
        if hit is not None:
            _overview_cache.move_to_end(key)
            return hit
        cached = _summary_cache.get(session_id)
    if cached is not None and cached[0] == stored:
        data = cached[1]
    else:
        data = summary_samples(db, session_id)
        with _overview_lock:
            _summary_cache[session_id] = (stored, data)
            while len(_summary_cache) > SUMMARY_CACHE_SIZE:
                _summary_cache.popitem(last=False)
    t = data["t"].astype(np.float64)
    x = data["x"].astype(np.float64)
    x_des = data["x_des"].astype(np.float64)
    columns = {
        "error_m": np.hypot(*(x - x_des).T) if data.size else np.zeros(0),
        "f_h_N": np.hypot(*data["f_h"].astype(np.float64).T) if data.size else np.zeros(0),
        "f_allowed_N": (
            np.hypot(*data["f_allowed"].astype(np.float64).T) if data.size else np.zeros(0)
        ),
        "k_p": data["k_p"].astype(np.float64),
    }
    charts = envelope(t, columns, width)
    stride = max(1, -(-data.size // trace_points))
    starts = np.arange(0, data.size, stride)
    region = np.maximum.reduceat(data["region"], starts) if data.size else np.zeros(0, np.uint8)
    answer = {
        "t0": float(t[0]) if t.size else 0.0,
        "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
        "samples": int(data.size),
        "charts": {
            "t": np.round(charts["t"] - (t[0] if t.size else 0.0), 3).tolist(),
            "error_cm": np.round(charts["error_m"] * 100, 3).tolist(),
            "force_n": np.round(charts["f_h_N"], 2).tolist(),
            "allowed_n": np.round(charts["f_allowed_N"], 2).tolist(),
            "k_p": np.round(charts["k_p"], 1).tolist(),
        },
        "trace": {
            "x": np.round(x[starts], 4).tolist(),
            "x_des": np.round(x_des[starts], 4).tolist(),
            "region": region.tolist(),
        },
        "radii": radii,
    }
    body = json.dumps(answer, separators=(",", ":")).encode()
    with _overview_lock:
        _overview_cache[key] = body
        while len(_overview_cache) > OVERVIEW_CACHE_SIZE:
            _overview_cache.popitem(last=False)
    return body


def events_of(db: Session, session_id: str) -> list[SessionEvent]:
    return list(
        db.scalars(
            select(SessionEvent)
            .where(SessionEvent.session_id == session_id)
            .order_by(SessionEvent.seq)
        )
    )


def param_changes_of(db: Session, session_id: str) -> list[SessionParamChange]:
    return list(
        db.scalars(
            select(SessionParamChange)
            .where(SessionParamChange.session_id == session_id)
            .order_by(SessionParamChange.seq, SessionParamChange.id)
        )
    )


def params_around(
    end: dict[str, Any], changes: list[SessionParamChange]
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """The full parameter sets just before and just after each of a session's live
    ``changes`` (in order), from its parameters at the ``end``: each change undone, newest
    first (a change stores only the values it changed)."""
    around: list[tuple[dict[str, Any], dict[str, Any]]] = []
    current = dict(end)
    for change in reversed(changes):
        before = {**current, **dict(change.params or {}).get("before", {})}
        around.append((before, current))
        current = before
    return around[::-1]


def notes_of(db: Session, session_id: str) -> list[SessionNote]:
    return list(
        db.scalars(
            select(SessionNote)
            .where(SessionNote.session_id == session_id)
            .order_by(SessionNote.created_at, SessionNote.id)
        )
    )


def apply_param_change(
    db: Session,
    row: TherapySession,
    *,
    seq: int,
    t: float,
    params: dict[str, Any],
    user: str = "",
    reason: str = "",
) -> SessionParamChange | None:
    """Record a live change the rig applied at sample ``seq`` (rig time ``t``, s) and make
    ``params`` (what the rig reports in force) the session's effective parameters. Nothing
    is recorded when no value changed."""
    before = dict(row.params or {})
    changed = {k: v for k, v in params.items() if k != "_derived" and before.get(k) != v}
    if not changed:
        return None
    change = SessionParamChange(
        session_id=row.id,
        seq=seq,
        t=t,
        a_h=params.get("a_h") if isinstance(params.get("a_h"), int | float) else None,
        params={"before": {k: before.get(k) for k in changed}, "after": changed},
        user=user[:100],
        reason=reason[:500],
    )
    db.add(change)
    row.params = {**before, **changed}
    return change


def close_on_server(row: TherapySession, state: SessionState, reason: str) -> bool:
    """End a running session on the server's side (``ended_at`` now, ``reason``); ``False``
    when it was not running (a finished session is never rewritten)."""
    if row.state != SessionState.RUNNING.value:
        return False
    row.state = state.value
    row.reason = reason[:500]
    row.ended_at = row.ended_at or utcnow()
    return True


def stored_span(db: Session, session_id: str) -> tuple[int, int | None, int | None]:
    """``(samples, first_seq, last_seq)`` actually stored for a session."""
    from sqlalchemy import func

    n, first, last = db.execute(
        select(
            func.coalesce(func.sum(TelemetryChunk.n), 0),
            func.min(TelemetryChunk.first_seq),
            func.max(TelemetryChunk.last_seq),
        ).where(TelemetryChunk.session_id == session_id)
    ).one()
    return int(n), first, last


def finalise_session(db: Session, session_id: str, missing: Sequence[Interval] = ()) -> None:
    """Compute and store the metrics of an ended session from its stored samples."""
    from controller.analysis.metrics import session_metrics

    row = db.get(TherapySession, session_id)
    if row is None:
        return
    end = row.last_seq if row.last_seq not in (None, -1) else None
    samples = load_samples(db, session_id, row.first_seq, end)
    events = [
        {"kind": e.kind, "detail": e.detail, "seq": e.seq, "t": e.t}
        for e in events_of(db, session_id)
    ]
    exercise = Exercise.model_validate(row.exercise) if row.exercise else None
    metrics = session_metrics(samples, exercise=exercise, events=events)
    # Missing samples: counted from what is actually in the database, over the session's
    # span (first_seq..last_seq as the rig reported them), never from the bookkeeping.
    first = row.first_seq if row.first_seq is not None else None
    last = row.last_seq if row.last_seq not in (None, -1) else None
    if samples.size:
        first = int(samples["seq"][0]) if first is None else first
        last = int(samples["seq"][-1]) if last is None else last
    if first is not None and last is not None and last >= first:
        seq = samples["seq"].astype(np.int64)
        inside = np.unique(seq[(seq >= first) & (seq <= last)])
        metrics["missing_samples"] = int(last - first + 1 - inside.size)
    else:
        metrics["missing_samples"] = int(sum(b - a + 1 for a, b in missing))
    metrics["gaps_filled"] = row.gaps_filled
    row.metrics = metrics
    row.samples_stored = int(samples.size)
    if samples.size:
        row.first_seq = row.first_seq if row.first_seq is not None else int(samples["seq"][0])
        row.last_seq = int(samples["seq"][-1]) if row.last_seq in (None, -1) else row.last_seq
    if row.state == SessionState.RUNNING.value:
        row.state = SessionState.STOPPED.value


def history_entry(db: Session, row: TherapySession) -> dict[str, Any]:
    """A finished session for progress: its metrics, the ``a_h`` in force at its end, the one
    it started with and every live change (rig sample ``seq``, rig time ``t`` in s)."""
    changes = param_changes_of(db, row.id)
    a_h = row.params.get("a_h")
    start = changes[0].params.get("before", {}).get("a_h", a_h) if changes else a_h
    return {
        **(row.metrics or {}),
        "state": row.state,
        "id": row.id,
        "a_h": a_h,
        "a_h_start": start,
        "a_h_changes": [{"seq": c.seq, "t": c.t, "a_h": c.a_h} for c in changes],
        "started_at": row.started_at.isoformat() if row.started_at else None,
    }


def recommendation(
    db: Session, patient: Patient, zone: tzinfo = UTC
) -> tuple[list[dict[str, Any]], dict[str, Any], float]:
    """``(history, recommendation, current a_h in m)`` of a patient: the finished sessions
    oldest first and :func:`server.sessions.progress.recommend_a_h` over them (sessions
    named by their day in the clinic's ``zone``)."""
    from server.patients.service import effective_params
    from server.sessions.progress import recommend_a_h

    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id)
        .order_by(TherapySession.created_at)
    )
    history = [history_entry(db, r) for r in rows if r.metrics is not None]
    current = effective_params(patient).a_h
    return history, recommend_a_h(history, current, zone=zone), current


def recommendation_key(rec: dict[str, Any]) -> dict[str, Any]:
    """What identifies a recommendation: a new one differs in one of these."""
    return {
        "recommended_a_h": rec["recommended_a_h"],
        "change": rec["change"],
        "based_on": [str(x) for x in rec.get("based_on", [])],
    }


#: The audit action of a dismissed recommendation.
DISMISSED = "recommendation_dismissed"


def dismissal_of(db: Session, patient_id: int, rec: dict[str, Any]) -> dict[str, Any] | None:
    """``{"at", "username", "reason"}`` when the patient's newest dismissal (audit trail)
    is of this very recommendation, else ``None``."""
    from server.audit.models import AuditEntry

    entry = db.scalars(
        select(AuditEntry)
        .where(
            AuditEntry.action == DISMISSED,
            AuditEntry.entity == "patient",
            AuditEntry.entity_id == str(patient_id),
        )
        .order_by(AuditEntry.id.desc())
        .limit(1)
    ).first()
    if entry is None or entry.new is None:
        return None
    dismissed = {k: entry.new.get(k) for k in ("recommended_a_h", "change", "based_on")}
    if dismissed != recommendation_key(rec):
        return None
    return {"at": entry.at.isoformat(), "username": entry.username, "reason": entry.reason}
