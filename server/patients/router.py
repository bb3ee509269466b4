"""Patient profiles (therapists and admins; engineers never see patients)."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import APIRouter, Query, Request

from server.audit.service import record
from server.deps import DB, AppSettings, PathId, Therapist
from server.errors import DomainError, conflict
from server.inputs import QUERY_TEXT
from server.patients import service
from server.patients.models import Patient
from server.patients.schemas import (
    Dismissal,
    EffectiveOut,
    LiveConfig,
    PatientCreate,
    PatientOut,
    PatientUpdate,
    PatientUpdated,
    RecommendationAnswer,
    RecommendationOut,
)
from server.ports import bridge_of
from server.sessions.models import TherapySession
from server.stages.schemas import RadiiOut
from server.stages.service import region_params, region_radii

router = APIRouter(prefix="/api/patients", tags=["patients"])
log = logging.getLogger("rehab.server.patients")


def _out(patient: Patient) -> PatientOut:
    effective = service.effective(patient)
    return PatientOut(
        id=patient.id,
        code=patient.code,
        name=patient.name,
        date_of_birth=patient.date_of_birth,
        affected_side=patient.affected_side,
        diagnosis=patient.diagnosis,
        notes=patient.notes,
        stage_id=patient.stage_id,
        stage_code=patient.stage.code,
        stage_name=patient.stage.name,
        stage_description=patient.stage.description,
        a_h=patient.a_h,
        overrides=dict(patient.overrides or {}),
        archived=patient.archived,
        created_at=patient.created_at,
        updated_at=patient.updated_at,
        effective=EffectiveOut(
            params=region_params(effective.params),
            radii=RadiiOut.of(region_radii(effective.params)),
            source=effective.source,
        ),
    )


@router.get("", response_model=list[PatientOut])
def list_patients(
    _: Therapist,
    db: DB,
    archived: bool = Query(default=False, description="list archived patients instead"),
    q: str | None = Query(
        default=None,
        max_length=100,
        description="part of the code or name",
        json_schema_extra=QUERY_TEXT,
    ),
) -> list[PatientOut]:
    return [_out(p) for p in service.list_patients(db, archived=archived, q=q)]


@router.post("", response_model=PatientOut, status_code=201)
def create_patient(body: PatientCreate, user: Therapist, db: DB) -> PatientOut:
    return _out(service.create_patient(db, user, body.model_dump()))


@router.get("/{patient_id}", response_model=PatientOut)
def get_patient(patient_id: PathId, _: Therapist, db: DB) -> PatientOut:
    return _out(service.get_patient(db, patient_id))


@router.patch("/{patient_id}", response_model=PatientUpdated)
def update_patient(
    patient_id: PathId, body: PatientUpdate, request: Request, user: Therapist, db: DB
) -> PatientUpdated:
    """Change some fields. A change of ``a_h``, ``stage_id`` or ``overrides`` is audited as
    ``parameter_changed`` and, when the patient has a running session, sent to its rig as a
    configuration request first: if the rig refuses it or does not answer, the request is a
    409 with the rig's reason and nothing is changed, so the record never disagrees with
    the rig. ``live_config`` tells what the rig answered."""
    patient = service.get_patient(db, patient_id)
    session = service.running_session(db, patient.id)
    update = service.update_patient(db, user, patient, body.changes(), body.reason)
    live = LiveConfig(sent=False, accepted=None, reason="parameters unchanged")
    if update.parameters_changed:
        live = _send_live_config(request, session, patient, body.reason, user.username)
    return PatientUpdated(**_out(patient).model_dump(), live_config=live)


def _send_live_config(
    request: Request,
    session: TherapySession | None,
    patient: Patient,
    reason: str,
    username: str,
) -> LiveConfig:
    """Ask the rig running the patient's session, if any, to take the new parameters; a
    refusal or silence raises a 409 so the request's unit of work rolls the change back."""
    if session is None:
        return LiveConfig(sent=False, accepted=None, reason="no running session")
    bridge = bridge_of(request)
    if bridge is None or not getattr(bridge, "running", True):
        text = "rig bridge not running; saved, applies from the next session"
        return LiveConfig(sent=False, accepted=None, reason=text)
    try:
        result = bridge.send_config(
            session, params=service.effective_params(patient), reason=reason, user=username
        )
    except TimeoutError as exc:
        log.warning("config for session %s: the rig did not answer", session.id)
        raise DomainError(
            409, f"rig {session.rig_id} did not answer in time; nothing was changed, try again"
        ) from exc
    except Exception as exc:  # the rig is unreachable: saved for the next session
        log.exception("config for session %s could not be sent", session.id)
        return LiveConfig(
            sent=False,
            accepted=None,
            reason=f"could not reach the rig ({type(exc).__name__}); saved for the next session",
        )
    if not result.accepted:
        raise DomainError(
            409, f"rig {session.rig_id} refused the change: {result.reason} Nothing was changed."
        )
    return LiveConfig(sent=True, accepted=True, reason=str(result.reason))


@router.post("/{patient_id}/archive", response_model=PatientOut)
def archive_patient(patient_id: PathId, user: Therapist, db: DB) -> PatientOut:
    """Archive instead of deleting: the patient leaves the default list, the history stays."""
    patient = service.get_patient(db, patient_id)
    return _out(service.set_archived(db, user, patient, True))


@router.post("/{patient_id}/unarchive", response_model=PatientOut)
def unarchive_patient(patient_id: PathId, user: Therapist, db: DB) -> PatientOut:
    patient = service.get_patient(db, patient_id)
    return _out(service.set_archived(db, user, patient, False))


def _current(
    db: DB, patient: Patient, body: RecommendationAnswer, settings: AppSettings
) -> dict[str, Any]:
    """The patient's recommendation now, which must be the one the client answers (after an
    approval, only the sessions since count: ``server.insight.recommendation``)."""
    from server.insight.recommendation import recommendation

    _, rec, current = recommendation(db, patient, settings.zone)
    if rec["change"] == "keep":
        raise conflict(f"there is nothing to answer: the recommendation is to keep a_h at "
                       f"{current * 100:.1f} cm")  # fmt: skip
    if body.change != rec["change"] or abs(body.recommended_a_h - rec["recommended_a_h"]) > 1e-9:
        raise conflict(
            f"the recommendation has changed (now {rec['change']} a_h to "
            f"{rec['recommended_a_h'] * 100:.1f} cm): reload the page"
        )
    return rec


@router.post("/{patient_id}/recommendation/dismiss", response_model=RecommendationOut)
def dismiss_recommendation(
    patient_id: PathId,
    body: RecommendationAnswer,
    user: Therapist,
    db: DB,
    settings: AppSettings,
) -> RecommendationOut:
    """Dismiss the recommended next ``a_h`` (audited ``recommendation_dismissed``: who, when,
    which recommendation, the optional reason). It stays dismissed until a new one differs
    (another value, change or set of sessions); ``a_h`` is not changed."""
    from server.sessions.service import DISMISSED, dismissal_of, recommendation_key

    patient = service.get_patient(db, patient_id)
    if patient.archived:
        raise conflict(f"patient {patient.code!r} is archived")
    rec = _current(db, patient, body, settings)
    record(db, user, DISMISSED, entity="patient", entity_id=patient.id,
           new=recommendation_key(rec), reason=body.reason)  # fmt: skip
    db.flush()
    dismissed = dismissal_of(db, patient.id, rec)
    return RecommendationOut(
        recommendation=rec, dismissed=Dismissal.model_validate(dismissed) if dismissed else None
    )


@router.post("/{patient_id}/recommendation/approve", response_model=RecommendationOut)
def approve_recommendation(
    patient_id: PathId,
    body: RecommendationAnswer,
    request: Request,
    user: Therapist,
    db: DB,
    settings: AppSettings,
) -> RecommendationOut:
    """Approve the recommended next ``a_h``: one change of the patient's ``a_h``, audited as
    ``parameter_changed`` with the reason ``recommendation approved (…)`` and once as
    ``recommendation_approved``, and sent to a running session's rig like any change (409
    with nothing changed if the rig refuses). The next recommendation needs new sessions at
    the new ``a_h``: approving again on the same sessions is a 409."""
    from server.insight.recommendation import APPROVED
    from server.sessions.service import recommendation_key

    patient = service.get_patient(db, patient_id)
    db.refresh(patient, with_for_update=True)  # one approval at a time per patient
    rec = _current(db, patient, body, settings)
    before = service.effective_params(patient).a_h
    why = (f"recommendation approved ({rec['change']} {before * 100:.1f} → "
           f"{rec['recommended_a_h'] * 100:.1f} cm)")  # fmt: skip
    reason = f"{why}: {body.reason}" if body.reason else why
    session = service.running_session(db, patient.id)
    update = service.update_patient(db, user, patient, {"a_h": rec["recommended_a_h"]}, reason)
    record(db, user, APPROVED, entity="patient", entity_id=patient.id,
           new=recommendation_key(rec) | {"a_h_before": before}, reason=body.reason)  # fmt: skip
    live = LiveConfig(sent=False, accepted=None, reason="parameters unchanged")
    if update.parameters_changed:
        live = _send_live_config(request, session, patient, reason, user.username)
    return RecommendationOut(
        recommendation=rec,
        dismissed=None,
        patient=PatientUpdated(**_out(patient).model_dump(), live_config=live),
    )
