"""Sessions: start, stop and emergency stop through the rig, history, plots, exports, the
live stream and a patient's progress."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Any

import numpy as np
from fastapi import APIRouter, Query, Request
from fastapi.responses import Response, StreamingResponse
from sqlalchemy import select

from controller.law import radii
from controller.protocol.messages import EXERCISE_PROBLEMS
from server.audit.service import record
from server.auth.models import Role, User, sees_patients
from server.auth.service import require_role
from server.auth.stopcap import EstopActor
from server.deps import (
    DB,
    MAX_ID,
    AppSettings,
    PathId,
    RigIdPath,
    SessionIdPath,
    Staff,
    Therapist,
)
from server.errors import DomainError, not_found
from server.media import EVENT_STREAM
from server.patients.models import Patient
from server.ports import bridge_of
from server.sessions import control, export, service
from server.sessions.models import SessionNote, SessionState, TherapySession
from server.sessions.progress import counts as counts_in_progress
from server.sessions.schemas import (
    CommandResult,
    ExerciseCheckIn,
    ExerciseCheckOut,
    ExerciseProblemOut,
    NoteIn,
    NoteOut,
    OverviewOut,
    ParamChangeOut,
    Reason,
    SessionCreate,
    SessionDetail,
    SessionOut,
)

router = APIRouter(prefix="/api", tags=["sessions"])


def _out(row: TherapySession, user: User, detail: bool = False, db: Any = None) -> SessionOut:
    model = SessionDetail if detail else SessionOut
    data = model.model_validate(row, from_attributes=True)
    if row.metrics is not None:
        data.counts_in_progress = counts_in_progress(
            {"state": row.state, "metrics": row.metrics, "params": row.params}
        )
    if sees_patients(user):
        data.patient_code = row.patient.code
        data.patient_name = row.patient.name
    if detail and db is not None:
        assert isinstance(data, SessionDetail)
        data.events = [_event(e) for e in service.events_of(db, row.id)]
        changes = service.param_changes_of(db, row.id)
        data.param_changes = [
            ParamChangeOut.model_validate(c, from_attributes=True) for c in changes
        ]
        around = service.params_around(row.params or {}, changes)
        for out, (before, after) in zip(data.param_changes, around, strict=True):
            out.radii_before, out.radii_after = _radii_of(before), _radii_of(after)
        if sees_patients(user):
            notes = service.notes_of(db, row.id)
            data.notes = [NoteOut.model_validate(n, from_attributes=True) for n in notes]
        else:  # free text and names may identify the patient
            for event in data.events:
                event.snapshot.pop("user", None)
                if event.kind == "config_applied":
                    event.detail = "configuration applied"
            for change in data.param_changes:
                change.user, change.reason = "", ""
    return data


def _event(e: Any) -> Any:
    from server.sessions.schemas import EventOut

    return EventOut.model_validate(e, from_attributes=True)


def _session(db: DB, session_id: str) -> TherapySession:
    row = db.get(TherapySession, session_id)
    if row is None:
        raise not_found("session")
    return row


@router.post("/sessions", response_model=SessionOut, status_code=201)
def create_session(body: SessionCreate, request: Request, user: Therapist, db: DB) -> SessionOut:
    """Create a session for a patient on a rig with the patient's effective parameters; with
    ``start`` (default) configure the rig and start it, reporting the rig's answer."""
    row = control.create(db, bridge_of(request), user, body)
    return _out(row, user)


@router.post("/exercise-check", response_model=ExerciseCheckOut)
def check_exercise(body: ExerciseCheckIn, request: Request, user: Therapist, db: DB) -> Any:
    """Would the rig take this exercise for this patient? The rig's own check (the values,
    the session's length, its reach with the patient's ``a_t``, the path's speed), without
    creating anything: the new-session page asks it as the therapist types. A refusal is
    an answer (``feasible`` false, the problem's code, words and numbers), not an error."""
    problem, against = control.check_exercise(
        db, bridge_of(request), body.patient_id, body.rig_id, body.exercise.exercise()
    )
    out = None
    if problem is not None:
        title = EXERCISE_PROBLEMS[problem.code]
        out = ExerciseProblemOut(title=title, **problem.model_dump())
    return ExerciseCheckOut(feasible=problem is None, problem=out, checked_against=against)


@router.post("/sessions/{session_id}/start", response_model=SessionOut)
def start_session(
    session_id: SessionIdPath, request: Request, user: Therapist, db: DB
) -> SessionOut:
    row = _session(db, session_id)
    if row.state != SessionState.CREATED.value:
        raise DomainError(409, f"session is {row.state}; only a created session can start")
    control.start(db, bridge_of(request), row, user)
    return _out(row, user)


def _command(
    request: Request,
    db: DB,
    user: User,
    rig_id: str,
    kind: control.CommandKind,
    session: TherapySession | None,
    reason: str,
    via: dict[str, Any] | None = None,
) -> CommandResult:
    """:func:`server.sessions.control.command` through the request's bridge, as the API's
    answer."""
    out = control.command(db, bridge_of(request), user, rig_id, kind, session, reason, via)
    return CommandResult(
        accepted=out.accepted,
        reason=out.reason,
        state=out.state,
        session=_out(out.session, user) if out.session else None,
    )


@router.post("/sessions/{session_id}/stop", response_model=CommandResult)
def stop_session(
    session_id: SessionIdPath, request: Request, user: Therapist, db: DB, body: Reason | None = None
) -> CommandResult:
    """Stop a running session (the body, with a ``reason`` for the audit trail, is optional).
    The rig is the authority: while its status runs the session, the stop is sent whatever
    the server's record says (a session the server closed early)."""
    row = _session(db, session_id)
    runs = control.answers(bridge_of(request), row.rig_id, row.id, running=True)
    if row.state != SessionState.RUNNING.value and not runs:
        raise DomainError(409, f"session is {row.state}, not running")
    return _command(request, db, user, row.rig_id, "stop", row, _why(body))


@router.post("/sessions/{session_id}/estop", response_model=CommandResult)
def estop_session(
    session_id: SessionIdPath,
    request: Request,
    actor: EstopActor,
    db: DB,
    body: Reason | None = None,
) -> CommandResult:
    """Emergency stop of the session's rig, whatever it is doing; no body needed. A
    therapist's sign-in, or a stop-only capability covering the rig (``X-Stop-Capability``,
    ``server.auth.stopcap``; the answer then carries no session)."""
    if actor.capability is None:
        require_role(actor.user, Role.THERAPIST)
    row = _session(db, session_id)
    actor.check(row.rig_id)
    return _estop(request, db, actor, row.rig_id, row, _why(body))


@router.post("/rigs/{rig_id}/estop", response_model=CommandResult)
def estop_rig(
    rig_id: RigIdPath, request: Request, actor: EstopActor, db: DB, body: Reason | None = None
) -> CommandResult:
    """Emergency stop of a rig, whatever it is doing; no body needed. A staff sign-in, or a
    stop-only capability covering the rig (``X-Stop-Capability``, ``server.auth.stopcap``:
    audited as its user's, ``via`` the capability; the answer then carries no session)."""
    actor.check(rig_id)
    return _estop(request, db, actor, rig_id, None, _why(body))


def _estop(
    request: Request,
    db: DB,
    actor: EstopActor,
    rig_id: str,
    session: TherapySession | None,
    reason: str,
) -> CommandResult:
    out = _command(request, db, actor.user, rig_id, "estop", session, reason, actor.audit())
    return out.model_copy(update={"session": None}) if actor.capability is not None else out


@router.post("/rigs/{rig_id}/reset", response_model=CommandResult)
def reset_rig(
    rig_id: RigIdPath, request: Request, user: Staff, db: DB, body: Reason | None = None
) -> CommandResult:
    """Clear a latched safety or emergency stop."""
    return _command(request, db, user, rig_id, "reset", None, _why(body))


def _why(body: Reason | None) -> str:
    return body.reason if body is not None else ""


@router.post("/sessions/{session_id}/cancel", response_model=SessionOut)
def cancel_session(
    session_id: SessionIdPath, user: Therapist, db: DB, body: Reason | None = None
) -> SessionOut:
    """Cancel a session that was created but never started (``cancelled``, audited)."""
    row = _session(db, session_id)
    control.cancel(db, row, user, _why(body))
    return _out(row, user)


@router.get("/sessions/{session_id}/notes", response_model=list[NoteOut])
def list_notes(session_id: SessionIdPath, user: Therapist, db: DB) -> list[NoteOut]:
    """Therapists' notes on a session, oldest first."""
    row = _session(db, session_id)
    return [NoteOut.model_validate(n, from_attributes=True) for n in service.notes_of(db, row.id)]


@router.post("/sessions/{session_id}/notes", response_model=NoteOut, status_code=201)
def add_note(session_id: SessionIdPath, body: NoteIn, user: Therapist, db: DB) -> NoteOut:
    """Add a therapist's note to a session (audited; the audit row holds its id and length,
    not its text)."""
    row = _session(db, session_id)
    note = SessionNote(session_id=row.id, author=user.username, text=body.text)
    db.add(note)
    db.flush()
    record(db, user, "session_note_added", entity="session", entity_id=row.id,
           new={"note_id": note.id, "chars": len(body.text)})  # fmt: skip
    return NoteOut.model_validate(note, from_attributes=True)


@router.get("/sessions", response_model=list[SessionOut])
def list_sessions(
    user: Staff,
    db: DB,
    patient_id: int | None = Query(default=None, ge=1, le=MAX_ID),
    state: SessionState | None = Query(default=None),
    limit: int = Query(default=100, ge=1, le=1000),
) -> list[SessionOut]:
    query = select(TherapySession).order_by(TherapySession.created_at.desc()).limit(limit)
    if patient_id is not None:
        query = query.where(TherapySession.patient_id == patient_id)
    if state is not None:
        query = query.where(TherapySession.state == state.value)
    return [_out(row, user) for row in db.scalars(query)]


@router.get("/sessions/{session_id}", response_model=SessionDetail)
def get_session(session_id: SessionIdPath, user: Staff, db: DB) -> SessionOut:
    return _out(_session(db, session_id), user, detail=True, db=db)


@router.get("/sessions/{session_id}/series")
def session_series(
    session_id: SessionIdPath,
    user: Staff,
    db: DB,
    max_points: int = Query(default=2000, ge=10, le=20000),
) -> dict[str, Any]:
    """Decimated series for plots (from the 50 Hz chunk summaries)."""
    row = _session(db, session_id)
    data: dict[str, Any] = dict(service.series(db, row.id, max_points))
    data["radii"] = radii(_law(row.params)).as_dict()
    return data


@router.get(
    "/sessions/{session_id}/overview",
    response_model=OverviewOut,
    responses={200: {"model": OverviewOut}},
)
def session_overview(
    session_id: SessionIdPath,
    user: Staff,
    db: DB,
    width: int = Query(default=1000, ge=100, le=4000, description="chart width, px"),
    trace_points: int = Query(default=6000, ge=100, le=20000),
) -> Response:
    """Everything the review page draws in one answer: the charts min/max-decimated to one
    bucket per pixel of ``width`` (spikes are kept), the hand's trace and the region radii
    (from the 50 Hz chunk summaries; cached while the stored telemetry is unchanged)."""
    row = _session(db, session_id)
    body = service.overview(db, row.id, width, trace_points, radii(_law(row.params)).as_dict())
    return Response(body, media_type="application/json")


def _radii_of(params: dict[str, Any]) -> dict[str, float] | None:
    """The region radii (m) of a full parameter set, ``None`` if it is not a valid one (a
    session recorded before a parameter existed)."""
    try:
        return dict(radii(_law(params)).as_dict())
    except (TypeError, ValueError):
        return None


def _law(params: dict[str, Any]) -> Any:
    from controller.law import LawParams

    known = {
        k: v for k, v in params.items() if k in LawParams.__dataclass_fields__ and k != "_derived"
    }
    for key in ("K_s", "L", "torque_limit"):
        if key in known and isinstance(known[key], list):
            known[key] = tuple(known[key])
    return LawParams(**known)


def _export(
    request: Request, session_id: str, produce: Callable[[Any, str], Iterator[bytes]]
) -> Iterator[bytes]:
    """``produce``'s bytes from a database session of the export's own: the request's unit
    of work ends when the handler returns, before a long download has been streamed."""
    with request.app.state.db.sessions() as db:
        yield from produce(db, session_id)


def _attachment(row: TherapySession, suffix: str) -> dict[str, str]:
    return {"Content-Disposition": f'attachment; filename="session-{row.id}{suffix}"'}


_CSV = {200: {"content": {"text/csv": {}}, "description": "CSV, its header first"}}


@router.get(
    "/sessions/{session_id}/export.csv",
    response_class=StreamingResponse,
    responses=_CSV,  # type: ignore[arg-type]
    description=(
        "Every stored sample at full rate, as CSV, one row per control period, in SI units, "
        "each column named with its unit: " + export.COLUMN_HELP + " About 170 bytes per "
        "row (a 30-minute session is about 300 MB), streamed from the stored chunks."
    ),
)
def export_csv(
    session_id: SessionIdPath, request: Request, user: Staff, db: DB
) -> StreamingResponse:
    """Every stored sample at full rate, as CSV (streamed)."""
    row = _session(db, session_id)
    return StreamingResponse(
        _export(request, row.id, export.full_rate_csv),
        media_type="text/csv",
        headers=_attachment(row, ".csv"),
    )


@router.get(
    "/sessions/{session_id}/export-50hz.csv",
    response_class=StreamingResponse,
    responses=_CSV,  # type: ignore[arg-type]
)
def export_summary_csv(
    session_id: SessionIdPath, request: Request, user: Staff, db: DB
) -> StreamingResponse:
    """The session at 50 Hz (one sample every 20 ms: time, hand and desired position, the
    patient's and the allowed force, region, sector, stiffness, flags), as CSV with units in
    the column names: what a spreadsheet wants, about a twentieth of the full-rate file."""
    row = _session(db, session_id)
    return StreamingResponse(
        _export(request, row.id, export.summary_csv),
        media_type="text/csv",
        headers=_attachment(row, "-50hz.csv"),
    )


@router.get(
    "/sessions/{session_id}/export.parquet",
    response_class=Response,
    responses={200: {"content": {"application/vnd.apache.parquet": {}}}},
)
def export_parquet(session_id: SessionIdPath, user: Staff, db: DB) -> Response:
    """Every stored sample at full rate as one Parquet file (columnar, zstd; the columns of
    the CSV export with their units, float32 sensors and the exact float64 time), for
    analysis tools (pandas, polars, R's arrow, DuckDB). About 5 bytes per sample."""
    row = _session(db, session_id)
    return Response(
        export.parquet_bytes(db, row.id),
        media_type="application/vnd.apache.parquet",
        headers=_attachment(row, ".parquet"),
    )


#: seconds of a running session's history a live stream starts with (the live page's window)
LIVE_BACKFILL_S = 20.0


@router.get(
    "/sessions/{session_id}/live",
    response_class=StreamingResponse,
    responses=EVENT_STREAM,
)
async def live(
    session_id: SessionIdPath, request: Request, user: Staff, db: DB
) -> StreamingResponse:
    """Server-sent events: the session's rig state at 50 Hz while it runs (``data:`` JSON
    with arrays ``seq, t, x, x_des, region, sector, f_h, f_allowed, k_p``, plus ``state``).
    The first event also carries ``so_far``: the session's samples stored until then, at
    the same 50 Hz, counted per region (``counts``, H-DR … SS-SR) up to ``through_seq``,
    so that a page opened mid-session shows the whole session's time in each region."""
    row = _session(db, session_id)
    rig_id = row.rig_id
    bridge = bridge_of(request)
    stored = service.summary_samples(db, session_id)
    so_far = {
        "counts": np.bincount(stored["region"], minlength=4)[:4].tolist(),
        "through_seq": int(stored["seq"][-1]) if stored.size else -1,
    }
    db.commit()  # no transaction stays open for the life of the stream
    return StreamingResponse(
        _live_events(request, bridge, rig_id, session_id, so_far), media_type="text/event-stream"
    )


async def _live_events(
    request: Request, bridge: Any, rig_id: str, session_id: str, so_far: dict[str, Any]
) -> AsyncIterator[str]:
    """Only this session's samples: first its last :data:`LIVE_BACKFILL_S` seconds (a page
    opened or reloaded mid-session draws its charts at once), then what is new every 50 ms;
    the stream ends with an ``end`` event once the rig no longer runs the session."""
    if bridge is None:
        yield 'event: error\ndata: {"detail": "bridge not running"}\n\n'
        return
    backlog = bridge.live_samples(rig_id, -1, session_id)
    last = -1
    if backlog.size:
        recent = backlog["seq"][backlog["t"] >= backlog["t"][-1] - LIVE_BACKFILL_S]
        last = int(recent[0]) - 1
    quiet = 0
    while not await request.is_disconnected():
        samples = bridge.live_samples(rig_id, last, session_id)
        live = bridge.live.get(rig_id)
        state = live.status.state if live is not None and live.status else "unknown"
        current = live.status.session_id if live is not None and live.status else ""
        if samples.size:  # the rig's own state at its newest sample, never an older copy
            state = state_of_flags(int(samples["flags"][-1]))
            last = int(samples["seq"][-1])
            payload = {
                "rig": rig_id,
                "session": session_id,
                "state": state,
                "seq": samples["seq"].tolist(),
                "t": np.round(samples["t"], 4).tolist(),
                "x": np.round(samples["x"], 5).tolist(),
                "x_des": np.round(samples["x_des"], 5).tolist(),
                "region": samples["region"].tolist(),
                "sector": samples["sector"].tolist(),
                "f_h": np.round(samples["f_h"], 3).tolist(),
                "f_allowed": np.round(samples["f_allowed"], 3).tolist(),
                "k_p": np.round(samples["k_p"], 2).tolist(),
            }
            if so_far:
                payload["so_far"], so_far = so_far, {}
            yield f"data: {json.dumps(payload)}\n\n"
            quiet = 0
        else:
            quiet += 1
            if current != session_id and quiet > 20:
                yield f"event: end\ndata: {json.dumps({'session': session_id, 'state': state})}\n\n"
                return
            if quiet % 40 == 0:
                yield ": keep-alive\n\n"
        await asyncio.sleep(0.05)


def state_of_flags(flags: int) -> str:
    """The rig state a telemetry sample's flags record."""
    from controller.protocol import telemetry as tm

    if flags & tm.FLAG_ESTOP:
        return "estop"
    if flags & tm.FLAG_STOPPED:
        return "stopped"
    return "running" if flags & tm.FLAG_SESSION else "idle"


@router.get("/patients/{patient_id}/progress")
def progress(patient_id: PathId, user: Therapist, db: DB, settings: AppSettings) -> dict[str, Any]:
    """Metrics across a patient's sessions and the recommended next ``a_h`` (approved or
    dismissed by the therapist: ``POST /api/patients/{id}/recommendation/approve|dismiss``);
    ``dismissed`` says who dismissed this very recommendation, when and why (else null);
    ``approved`` the newest approval (who, when, ``a_h`` before and after; the sessions
    before it no longer count for the next recommendation)."""
    from server.sessions.progress import progress_series

    patient = db.get(Patient, patient_id)
    if patient is None:
        raise not_found("patient")
    from server.insight.recommendation import approval_of, last_approval, recommendation

    history, rec, current = recommendation(db, patient, settings.zone)
    return {
        "patient_id": patient_id,
        "sessions": [
            {
                "id": h["id"],
                "started_at": h["started_at"],
                "state": h["state"],
                "a_h": h["a_h"],
                "a_h_start": h["a_h_start"],
                "a_h_changes": h["a_h_changes"],
            }
            for h in history
        ],
        "series": progress_series(history),
        "recommendation": rec,
        "dismissed": service.dismissal_of(db, patient.id, rec),
        "approved": approval_of(last_approval(db, patient.id)),
        "current_a_h": current,
    }
