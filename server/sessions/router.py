"""Sessions: start, stop and emergency stop through the rig, history, plots, exports, the
live stream and a patient's progress."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Iterator
from typing import Any

import numpy as np
from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from sqlalchemy import select

from controller.law import radii
from controller.protocol import RegionParams
from server.audit.service import record
from server.auth.models import Role, User
from server.deps import DB, MAX_ID, PathId, Staff, Therapist
from server.errors import DomainError, not_found
from server.patients.models import Patient
from server.sessions import service
from server.sessions.models import SessionState, TherapySession
from server.sessions.schemas import CommandResult, Reason, SessionCreate, SessionDetail, SessionOut

router = APIRouter(prefix="/api", tags=["sessions"])


def _bridge(request: Request) -> Any:
    bridge = request.app.state.bridge
    if bridge is None or not bridge.running:
        raise DomainError(
            409, "the Zenoh bridge is not running: sessions need a rig on the network"
        )
    return bridge


def _sees_patients(user: User) -> bool:
    return user.role in (Role.ADMIN.value, Role.THERAPIST.value)


def _out(row: TherapySession, user: User, detail: bool = False, db: Any = None) -> SessionOut:
    model = SessionDetail if detail else SessionOut
    data = model.model_validate(row, from_attributes=True)
    if _sees_patients(user):
        data.patient_code = row.patient.code
        data.patient_name = row.patient.name
    if detail and db is not None:
        assert isinstance(data, SessionDetail)
        data.events = [_event(e) for e in service.events_of(db, row.id)]
        if not _sees_patients(user):  # free text and names may identify the patient
            for event in data.events:
                event.snapshot.pop("user", None)
                if event.kind == "config_applied":
                    event.detail = "configuration applied"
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
    from server.patients.service import effective_params

    patient = db.get(Patient, body.patient_id)
    if patient is None or patient.archived:
        raise DomainError(422, f"patient {body.patient_id} does not exist or is archived")
    params = effective_params(patient)
    row = service.create_session(
        db, patient, body.rig_id, body.exercise, params.to_dict(), user.username
    )
    record(
        db,
        user,
        "session_created",
        entity="session",
        entity_id=row.id,
        new={
            "patient_id": patient.id,
            "rig_id": body.rig_id,
            "exercise": body.exercise.model_dump(),
            "a_h": params.a_h,
        },
    )
    if body.start:
        _start(request, db, row, user)
    return _out(row, user)


def _start(request: Request, db: DB, row: TherapySession, user: User) -> None:
    bridge = _bridge(request)
    params = row.params
    region = RegionParams(**{k: v for k, v in params.items() if k in RegionParams.model_fields})
    from controller.protocol import Exercise

    try:
        ack = bridge.configure(
            row.rig_id,
            params=region,
            exercise=Exercise(**row.exercise),
            reason=f"session {row.id}",
            user=user.username,
        )
        if not ack.accepted:
            row.state, row.reason = SessionState.ABORTED.value, f"rig refused: {ack.reason}"
            raise DomainError(409, f"rig {row.rig_id} refused the configuration: {ack.reason}")
        started = bridge.command(row.rig_id, "start", row.id)
    except TimeoutError as exc:
        row.state, row.reason = SessionState.ABORTED.value, "rig did not answer"
        raise DomainError(409, f"rig {row.rig_id} did not answer ({exc}); is it online?") from exc
    if not started.accepted:
        row.state, row.reason = SessionState.ABORTED.value, f"rig refused: {started.reason}"
        raise DomainError(409, f"rig {row.rig_id} refused to start: {started.reason}")
    from server.db import utcnow

    row.state, row.started_at, row.first_seq = (
        SessionState.RUNNING.value,
        utcnow(),
        started.first_seq,
    )
    bridge.track_session(row.id, row.rig_id, started.first_seq)
    record(
        db,
        user,
        "session_started",
        entity="session",
        entity_id=row.id,
        new={"rig_id": row.rig_id, "first_seq": started.first_seq},
    )


@router.post("/sessions/{session_id}/start", response_model=SessionOut)
def start_session(session_id: str, request: Request, user: Therapist, db: DB) -> SessionOut:
    row = _session(db, session_id)
    if row.state != SessionState.CREATED.value:
        raise DomainError(409, f"session is {row.state}; only a created session can start")
    _start(request, db, row, user)
    return _out(row, user)


def _command(
    request: Request,
    db: DB,
    user: User,
    rig_id: str,
    kind: str,
    session: TherapySession | None,
    reason: str,
) -> CommandResult:
    bridge = _bridge(request)
    try:
        ack = bridge.command(rig_id, kind, session.id if session else "")
    except TimeoutError as exc:
        raise DomainError(409, f"rig {rig_id} did not answer ({exc}); is it online?") from exc
    action = {"stop": "session_stopped", "estop": "emergency_stop", "reset": "rig_reset"}[kind]
    record(
        db,
        user,
        action,
        entity="session" if session else "rig",
        entity_id=session.id if session else rig_id,
        new={"accepted": ack.accepted, "state": ack.state, "rig_id": rig_id},
        reason=reason,
    )
    running = session is not None and session.state == SessionState.RUNNING.value
    if session is not None and running and ack.accepted and kind in ("stop", "estop"):
        if kind == "estop":
            session.reason = f"emergency stop by {user.username}"
        if ack.last_seq is not None and kind == "stop":
            session.last_seq = ack.last_seq
    return CommandResult(
        accepted=ack.accepted,
        reason=ack.reason,
        state=ack.state,
        session=_out(session, user) if session else None,
    )


@router.post("/sessions/{session_id}/stop", response_model=CommandResult)
def stop_session(
    session_id: str, request: Request, user: Therapist, db: DB, body: Reason | None = None
) -> CommandResult:
    """Stop a running session (the body, with a ``reason`` for the audit trail, is optional)."""
    row = _session(db, session_id)
    if row.state != SessionState.RUNNING.value:
        raise DomainError(409, f"session is {row.state}, not running")
    return _command(request, db, user, row.rig_id, "stop", row, _why(body))


@router.post("/sessions/{session_id}/estop", response_model=CommandResult)
def estop_session(
    session_id: str, request: Request, user: Therapist, db: DB, body: Reason | None = None
) -> CommandResult:
    """Emergency stop of the session's rig, whatever it is doing; no body needed."""
    row = _session(db, session_id)
    return _command(request, db, user, row.rig_id, "estop", row, _why(body))


@router.post("/rigs/{rig_id}/estop", response_model=CommandResult)
def estop_rig(
    rig_id: str, request: Request, user: Staff, db: DB, body: Reason | None = None
) -> CommandResult:
    """Emergency stop of a rig, whatever it is doing; no body needed."""
    return _command(request, db, user, rig_id, "estop", None, _why(body))


@router.post("/rigs/{rig_id}/reset", response_model=CommandResult)
def reset_rig(
    rig_id: str, request: Request, user: Staff, db: DB, body: Reason | None = None
) -> CommandResult:
    """Clear a latched safety or emergency stop."""
    return _command(request, db, user, rig_id, "reset", None, _why(body))


def _why(body: Reason | None) -> str:
    return body.reason if body is not None else ""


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
def get_session(session_id: str, user: Staff, db: DB) -> SessionOut:
    return _out(_session(db, session_id), user, detail=True, db=db)


@router.get("/sessions/{session_id}/series")
def session_series(
    session_id: str, user: Staff, db: DB, max_points: int = Query(default=2000, ge=10, le=20000)
) -> dict[str, Any]:
    """Decimated series for plots (from the 50 Hz chunk summaries)."""
    row = _session(db, session_id)
    data: dict[str, Any] = dict(service.series(db, row.id, max_points))
    data["radii"] = radii(_law(row.params)).as_dict()
    return data


def _law(params: dict[str, Any]) -> Any:
    from controller.law import LawParams

    known = {
        k: v for k, v in params.items() if k in LawParams.__dataclass_fields__ and k != "_derived"
    }
    for key in ("K_s", "L", "torque_limit"):
        if key in known and isinstance(known[key], list):
            known[key] = tuple(known[key])
    return LawParams(**known)


@router.get("/sessions/{session_id}/export.csv")
def export_csv(session_id: str, user: Staff, db: DB) -> StreamingResponse:
    """Every stored sample at full rate, as CSV."""
    row = _session(db, session_id)
    chunks = list(service.iter_chunks(db, row.id))

    def lines() -> Iterator[str]:
        yield service.csv_header()
        for chunk in chunks:
            yield from service.csv_rows(chunk)

    headers = {"Content-Disposition": f'attachment; filename="session-{row.id}.csv"'}
    return StreamingResponse(lines(), media_type="text/csv", headers=headers)


@router.get("/sessions/{session_id}/live")
async def live(session_id: str, request: Request, user: Staff, db: DB) -> StreamingResponse:
    """Server-sent events: the session's rig state at 50 Hz while it runs (``data:`` JSON
    with arrays ``seq, t, x, x_des, region, sector, f_h, k_p``, plus ``state``)."""
    row = _session(db, session_id)
    rig_id = row.rig_id
    bridge = request.app.state.bridge
    return StreamingResponse(
        _live_events(request, bridge, rig_id, session_id), media_type="text/event-stream"
    )


async def _live_events(
    request: Request, bridge: Any, rig_id: str, session_id: str
) -> AsyncIterator[str]:
    """Only this session's samples, from about a second before the request on; the stream
    ends with an ``end`` event once the rig no longer runs the session."""
    if bridge is None:
        yield 'event: error\ndata: {"detail": "bridge not running"}\n\n'
        return
    backlog = bridge.live_samples(rig_id, -1, session_id)
    last = int(backlog["seq"][-1]) - 1000 if backlog.size else -1
    quiet = 0
    while not await request.is_disconnected():
        samples = bridge.live_samples(rig_id, last, session_id)
        live = bridge.live.get(rig_id)
        state = live.status.state if live is not None and live.status else "unknown"
        current = live.status.session_id if live is not None and live.status else ""
        if samples.size:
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
                "k_p": np.round(samples["k_p"], 2).tolist(),
            }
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


@router.get("/patients/{patient_id}/progress")
def progress(patient_id: PathId, user: Therapist, db: DB) -> dict[str, Any]:
    """Metrics across a patient's sessions and the recommended next ``a_h`` (to be approved
    by the therapist, who applies it by updating the patient)."""
    from server.patients.service import effective_params
    from server.sessions.progress import progress_series, recommend_a_h

    patient = db.get(Patient, patient_id)
    if patient is None:
        raise not_found("patient")
    rows = list(
        db.scalars(
            select(TherapySession)
            .where(TherapySession.patient_id == patient_id)
            .order_by(TherapySession.created_at)
        )
    )
    history = [
        {
            **(r.metrics or {}),
            "state": r.state,
            "id": r.id,
            "a_h": r.params.get("a_h"),
            "started_at": r.started_at.isoformat() if r.started_at else None,
        }
        for r in rows
        if r.metrics is not None
    ]
    current = effective_params(patient).a_h
    return {
        "patient_id": patient_id,
        "sessions": [
            {"id": h["id"], "started_at": h["started_at"], "state": h["state"], "a_h": h["a_h"]}
            for h in history
        ],
        "series": progress_series(history),
        "recommendation": recommend_a_h(history, current),
        "current_a_h": current,
    }
