"""Insight endpoints: what-if replay (and adopting its ``a_h``), safety-stop forensics per
session and per patient, the session report (PDF) and the patient's FHIR R4 export.

Every refusal is a problem-details 4xx (409/429 for a busy replay, 422 for a session that
cannot be replayed or a parameter out of bounds); a replay that overruns its budget is a 503.
"""

from __future__ import annotations

import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated, Any

from fastapi import APIRouter, FastAPI, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.law import LawParams
from server.db import utcnow
from server.deps import DB, AppSettings, PathId, SessionIdPath, Staff, Therapist
from server.errors import DomainError, not_found
from server.inputs import Id, Line, Number
from server.insight import forensics
from server.insight.models import LatestWhatIf
from server.insight.simdata import law_params
from server.media import JSON_OBJECT, only
from server.patients.models import Patient
from server.sessions.models import SessionState, TherapySession
from server.stages.models import Stage


@asynccontextmanager
async def _warm_replays(app: FastAPI) -> AsyncIterator[None]:
    """At the app's startup, start the what-if worker and warm it in the background (it
    does not delay startup or readiness; see :mod:`server.insight.worker`). The worker
    belongs to the process, not to one app: it stays for the next app of the process."""
    from server.insight import worker

    settings = getattr(app.state, "settings", None)
    worker.pool().prestart(getattr(settings, "database_url", None))
    yield


router = APIRouter(prefix="/api", tags=["insight"], lifespan=_warm_replays)

#: Sessions in these states can be replayed, reported and exported.
ENDED = (SessionState.COMPLETED.value, SessionState.STOPPED.value, SessionState.ABORTED.value)


class WhatIfIn(BaseModel):
    """Another free band ``a_h`` (m) and/or another recovery stage for the replay; what is
    not given keeps the session's own parameters."""

    model_config = ConfigDict(extra="forbid")
    a_h: Number | None = Field(default=None, description="free-band radius for the replay, m")
    stage_id: Id | None = Field(default=None, description="replay with this stage's parameters")


class AdoptIn(BaseModel):
    """Adopt the ``a_h`` (m) of this user's latest what-if on the session as the patient's."""

    model_config = ConfigDict(extra="forbid")
    a_h: Number = Field(description="the a_h of the what-if to adopt, m")
    reason: Annotated[str, Line(300)] = Field(default="", description="added to the reason")


def _session(db: DB, session_id: str) -> TherapySession:
    row = db.get(TherapySession, session_id)
    if row is None:
        raise not_found("session")
    return row


def _ended(row: TherapySession, what: str) -> None:
    if row.state not in ENDED:
        raise DomainError(409, f"session is {row.state}; {what} needs a session that has ended")


def _replay_params(db: DB, row: TherapySession, body: WhatIfIn) -> LawParams:
    base = dict(row.params or {})
    if body.stage_id is not None:
        stage = db.get(Stage, body.stage_id)
        if stage is None:
            raise DomainError(422, f"stage_id {body.stage_id} does not exist")
        base.update(stage.params)
    if body.a_h is not None:
        base["a_h"] = body.a_h
    return law_params(base)


def _remember(db: Session, user: str, session_id: str, a_h: float, reason: str) -> None:
    """Keep ``user``'s latest what-if on the session (what "adopt" refers to) in the
    database, so that any API replica can adopt it."""
    db.merge(
        LatestWhatIf(username=user, session_id=session_id, a_h=a_h, reason=reason, at=utcnow())
    )


@router.post("/sessions/{session_id}/what-if")
def what_if(
    session_id: SessionIdPath, body: WhatIfIn, request: Request, user: Therapist, db: DB
) -> dict[str, Any]:
    """Re-run the session's exercise in the simulator with another ``a_h`` (or stage),
    driven by a patient model fitted to the session's recording; the predicted metrics
    beside the recorded ones (same window: from the path's start to the end). One replay at
    a time per user (429) and on the server (409); bounded in CPU and wall time (503)."""
    from server.insight import worker

    row = _session(db, session_id)
    _ended(row, "a what-if replay")
    if not row.exercise:
        raise DomainError(422, "the session has no exercise to replay")
    params = _replay_params(db, row, body)
    original = law_params(row.params or {})
    url = request.app.state.settings.database_url
    db.commit()  # no transaction stays open during the replay
    try:
        result = worker.pool().run(user.username, worker.job, url, row.id, params.to_dict())
    except worker.UserBusyError as exc:
        raise DomainError(
            429,
            "you already have a what-if replay running; wait for it to finish",
            headers={"Retry-After": "5"},
        ) from exc
    except worker.BusyError as exc:
        raise DomainError(
            409, "another what-if replay is running on this server; try again in a few seconds"
        ) from exc
    except worker.OverrunError as exc:
        raise DomainError(503, f"the what-if could not finish: {exc}") from exc
    if "error" in result:
        raise DomainError(int(result.get("status", 422)), str(result["error"]))
    out = {
        "session_id": row.id,
        "patient_id": row.patient_id,
        "params": {"a_h": params.a_h, "stage_id": body.stage_id},
        "original": {"a_h": original.a_h},
        **result,
    }
    out["adopt"] = {
        "path": f"/api/sessions/{row.id}/what-if/adopt",
        "body": {"a_h": params.a_h},
        "reason": _adopt_reason(row.id, params.a_h, out),
    }
    _remember(db, user.username, row.id, params.a_h, str(out["adopt"]["reason"]))
    return out


def _pct(value: Any) -> str:
    return "n/a" if not isinstance(value, int | float) else f"{100.0 * value:.0f}%"


def _adopt_reason(session_id: str, a_h: float, result: dict[str, Any]) -> str:
    rec, pre = result["recorded"], result["predicted"]
    hdr_r = (rec.get("time_fraction") or {}).get("H-DR")
    hdr_p = (pre.get("time_fraction") or {}).get("H-DR")
    return (
        f"what-if on session {session_id[:8]}: a_h {100 * a_h:.1f} cm predicts "
        f"{_pct(hdr_p)} of the time in H-DR (recorded {_pct(hdr_r)})"
        + ("; predicts a safety stop" if pre.get("safety_stop") else "")
    )


@router.post("/sessions/{session_id}/what-if/adopt")
def adopt(session_id: SessionIdPath, body: AdoptIn, user: Therapist, db: DB) -> dict[str, Any]:
    """Make the ``a_h`` of this user's latest what-if on the session the patient's ``a_h``:
    the patients' audited parameter change, with the what-if as its reason. Refused (409)
    without such a what-if, or while the patient has a running session (change it on the
    patient's page, which reaches the rig)."""
    from server.patients import service as patients

    row = _session(db, session_id)
    latest = db.get(LatestWhatIf, (user.username, row.id))
    if latest is None or abs(latest.a_h - body.a_h) > 1e-9:
        raise DomainError(
            409, f"no what-if with a_h = {body.a_h:g} m on this session by you; run it first"
        )
    patient = patients.get_patient(db, row.patient_id)
    if patients.running_session(db, patient.id) is not None:
        raise DomainError(
            409, "the patient has a running session; change a_h on the patient's page"
        )
    reason = latest.reason
    if body.reason:
        reason = f"{reason}; {body.reason}"
    update = patients.update_patient(db, user, patient, {"a_h": body.a_h}, reason[:500])
    return {
        "patient_id": patient.id,
        "a_h": patient.a_h,
        "changed": bool(update.changed),
        "reason": reason[:500],
    }


@router.get("/sessions/{session_id}/stops")
def session_stops(
    session_id: SessionIdPath,
    user: Staff,
    db: DB,
    step: int = Query(default=1, ge=1, le=100, description="keep every step-th sample"),
) -> dict[str, Any]:
    """Every safety stop, emergency stop and fault of the session: what tripped, value
    against limit, the samples from 2 s before to 1 s after (full rate with ``step=1``), and
    one sentence in words."""
    row = _session(db, session_id)
    stops = forensics.session_stops(db, row, step=step)
    return {"session_id": row.id, "count": len(stops), "stops": stops}


@router.get("/patients/{patient_id}/stops")
def patient_stops(patient_id: PathId, user: Therapist, db: DB) -> dict[str, Any]:
    """Stops across the patient's sessions: how often and why (oldest session first)."""
    if db.get(Patient, patient_id) is None:
        raise not_found(f"patient {patient_id}")
    rows = list(
        db.scalars(
            select(TherapySession)
            .where(TherapySession.patient_id == patient_id)
            .order_by(TherapySession.created_at)
        )
    )
    per_session = [(r, forensics.session_stops(db, r, step=100)) for r in rows]
    return {"patient_id": patient_id, **forensics.summarise_stops(per_session)}


@router.get(
    "/sessions/{session_id}/report.pdf",
    response_class=Response,
    responses={200: {"content": {"application/pdf": {}}}},
)
def report_pdf(
    session_id: SessionIdPath, user: Therapist, db: DB, settings: AppSettings
) -> Response:
    """The session report for the patient's file (PDF; therapists and admins)."""
    from server.insight.report import session_report

    row = _session(db, session_id)
    if row.state in (SessionState.CREATED.value, SessionState.CANCELLED.value):
        raise DomainError(409, f"session is {row.state}; it has nothing to report")
    pdf = session_report(db, row, settings.zone)
    headers = {"Content-Disposition": f'attachment; filename="session-{row.id}.pdf"'}
    return Response(pdf, media_type="application/pdf", headers=headers)


@router.get(
    "/patients/{patient_id}/fhir",
    response_class=Response,
    responses=only("application/fhir+json", "a FHIR R4 Bundle", JSON_OBJECT),
)
def patient_fhir(patient_id: PathId, user: Therapist, db: DB) -> Response:
    """The patient, a Procedure per ended session and an Observation per session metric, as
    a FHIR R4 Bundle (``application/fhir+json``)."""
    from server.insight.fhir import patient_bundle

    patient = db.get(Patient, patient_id)
    if patient is None:
        raise not_found(f"patient {patient_id}")
    bundle = patient_bundle(db, patient)
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", patient.code).strip("_") or str(patient.id)
    headers = {"Content-Disposition": f'attachment; filename="patient-{name}-fhir.json"'}
    return Response(
        bundle.model_dump_json(exclude_none=True),
        media_type="application/fhir+json",
        headers=headers,
    )
