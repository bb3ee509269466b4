"""Patient profiles (therapists and admins; engineers never see patients)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Query, Request

from server.deps import DB, PathId, Therapist
from server.errors import DomainError
from server.patients import service
from server.patients.models import Patient
from server.patients.schemas import (
    EffectiveOut,
    LiveConfig,
    PatientCreate,
    PatientOut,
    PatientUpdate,
    PatientUpdated,
)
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
    q: str | None = Query(default=None, max_length=100, description="part of the code or name"),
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
    bridge = getattr(request.app.state, "bridge", None)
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
