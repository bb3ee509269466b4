"""Patient profiles and their effective region parameters (no I/O beyond the database;
the router talks to the rig bridge)."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from datetime import date
from typing import Any

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from controller.law import LawParams, ParameterError
from controller.law.loop import NOMINAL_RATE_HZ, check_loop
from controller.protocol.messages import WORKSPACE
from server.audit.service import record
from server.auth.models import User
from server.bootstrap import STAGE_FIELDS
from server.errors import conflict, invalid, not_found
from server.patients.models import Patient
from server.patients.schemas import Source
from server.sessions.models import SessionState, TherapySession
from server.stages.models import Stage

#: Region parameters a patient may override besides ``a_h`` (which has its own column).
OVERRIDE_KEYS: tuple[str, ...] = tuple(name for name in STAGE_FIELDS if name != "a_h")

#: Fields whose change alters the law a session runs with.
PARAMETER_FIELDS = frozenset({"a_h", "stage_id", "overrides"})

_FIELDS = (
    "code",
    "name",
    "date_of_birth",
    "affected_side",
    "diagnosis",
    "notes",
    "stage_id",
    "a_h",
    "overrides",
)


@dataclass(frozen=True)
class Effective:
    """A patient's effective law parameters and where each region parameter came from."""

    params: LawParams
    source: dict[str, Source]


def _merged(patient: Patient) -> tuple[dict[str, Any], dict[str, Source]]:
    values: dict[str, Any] = dict(patient.stage.params)
    source: dict[str, Source] = dict.fromkeys(STAGE_FIELDS, "stage")
    if patient.a_h is not None:
        values["a_h"] = patient.a_h
        source["a_h"] = "patient"
    for name, value in (patient.overrides or {}).items():
        values[name] = value
        source[name] = "patient"
    return values, source


@functools.lru_cache(maxsize=4096)
def _law_params_of(key: str) -> LawParams:
    """``LawParams`` of a canonical JSON key (frozen, so shared safely): deriving the radii
    costs about 1 ms, which a list of 500 patients would otherwise pay 500 times."""
    return _stable(LawParams(**json.loads(key)))


def _stable(params: LawParams) -> LawParams:
    """``params`` if stable in the product's loop (1 kHz, its arm; the rig checks again at
    its own rate), else the :class:`ParameterError` saying why (a 422)."""
    check_loop(params, 1.0 / NOMINAL_RATE_HZ, _NOMINAL_MASS)
    return params


_NOMINAL_MASS = tuple(float(v) for v in WORKSPACE.theta()[:3])


def _law_params(values: dict[str, Any]) -> LawParams:
    """``LawParams(**values)``; every refusal becomes a 422 naming the parameter."""
    try:
        if not all(isinstance(v, str | int | float | None) for v in values.values()):
            return _stable(LawParams(**values))  # sequences keep their type: no cache
        try:
            key = json.dumps(values, sort_keys=True, allow_nan=False)
        except ValueError:  # NaN or infinity: LawParams names the parameter
            return _stable(LawParams(**values))
        return _law_params_of(key)
    except ParameterError:
        raise
    except (ValueError, TypeError) as exc:
        raise invalid(str(exc)) from exc


def effective(patient: Patient) -> Effective:
    """The stage preset's parameters, then the patient's ``a_h``, then ``overrides``."""
    values, source = _merged(patient)
    return Effective(params=_law_params(values), source=source)


def effective_params(patient: Patient) -> LawParams:
    """The law parameters a session of ``patient`` runs with: the stage preset's region
    parameters, replaced by the patient's ``a_h`` when set, then by ``overrides``; the rest
    keep :class:`LawParams` defaults. Raises :class:`ParameterError` (422) if invalid."""
    return effective(patient).params


def check_a_h(value: float | None) -> None:
    """``a_h`` within ``BOUNDS["a_h"]``, else :class:`ParameterError` naming it."""
    if value is not None:
        LawParams(a_h=value)


def check_overrides(overrides: dict[str, Any]) -> None:
    """Only region parameters, each valid on its own (:class:`LawParams` decides)."""
    unknown = sorted(set(overrides) - set(OVERRIDE_KEYS))
    if unknown:
        raise invalid(
            f"override {', '.join(unknown)} is not allowed; "
            f"the overridable parameters are {', '.join(OVERRIDE_KEYS)}"
        )
    reading = overrides.get("a_r_reading", "paper")
    if reading not in ("paper", "exact"):
        raise invalid(f"a_r_reading = {reading!r} must be 'paper' or 'exact'")
    _law_params(overrides)


def _stage(db: Session, stage_id: int) -> Stage:
    stage = db.get(Stage, stage_id)
    if stage is None:
        raise invalid(f"stage_id {stage_id} does not exist")
    return stage


def _check_code_free(db: Session, code: str, patient_id: int | None = None) -> None:
    query = select(Patient.id).where(func.lower(Patient.code) == code.lower())
    if patient_id is not None:
        query = query.where(Patient.id != patient_id)
    if db.scalar(query) is not None:
        raise conflict(f"a patient with code {code!r} already exists")


def _snapshot(patient: Patient, names: tuple[str, ...] = _FIELDS) -> dict[str, Any]:
    """JSON-ready values of ``names`` for the audit trail."""
    out: dict[str, Any] = {}
    for name in names:
        value = getattr(patient, name)
        out[name] = value.isoformat() if isinstance(value, date) else value
    if "overrides" in out:
        out["overrides"] = dict(out["overrides"] or {})
    return out


def get_patient(db: Session, patient_id: int) -> Patient:
    patient = db.get(Patient, patient_id)
    if patient is None:
        raise not_found(f"patient {patient_id}")
    return patient


def list_patients(db: Session, *, archived: bool = False, q: str | None = None) -> list[Patient]:
    """Patients by code; ``q`` matches part of the code or name, ignoring case."""
    query = select(Patient).where(Patient.archived == archived).order_by(Patient.code)
    if q:
        query = query.where(
            or_(
                Patient.code.icontains(q, autoescape=True),
                Patient.name.icontains(q, autoescape=True),
            )
        )
    return list(db.scalars(query))


def create_patient(db: Session, user: User, fields: dict[str, Any]) -> Patient:
    """A new patient from validated request ``fields`` (see ``PatientCreate``)."""
    _check_code_free(db, fields["code"])
    stage = _stage(db, fields["stage_id"])
    check_a_h(fields.get("a_h"))
    check_overrides(fields.get("overrides") or {})
    patient = Patient(**fields)
    patient.stage = stage
    effective_params(patient)
    db.add(patient)
    db.flush()
    record(
        db, user, "patient_created", entity="patient", entity_id=patient.id, new=_snapshot(patient)
    )
    return patient


@dataclass(frozen=True)
class Update:
    """The outcome of :func:`update_patient`: what changed, and whether the law did."""

    patient: Patient
    changed: dict[str, tuple[Any, Any]]

    @property
    def parameters_changed(self) -> bool:
        return bool(PARAMETER_FIELDS & set(self.changed))


def update_patient(
    db: Session, user: User, patient: Patient, changes: dict[str, Any], reason: str = ""
) -> Update:
    """Apply a partial update; audit ``patient_updated`` (changed fields only) and, for
    ``a_h``, ``stage_id`` or ``overrides``, ``parameter_changed``, both with ``reason``."""
    if patient.archived:
        raise conflict(f"patient {patient.code!r} is archived; unarchive it to change it")
    before = _snapshot(patient)
    if "code" in changes:
        _check_code_free(db, changes["code"], patient.id)
    if "stage_id" in changes:
        patient.stage = _stage(db, changes["stage_id"])
    if "a_h" in changes:
        check_a_h(changes["a_h"])
    if "overrides" in changes:
        check_overrides(changes["overrides"])
    for name, value in changes.items():
        setattr(patient, name, dict(value) if name == "overrides" else value)
    effective_params(patient)
    after = _snapshot(patient)
    changed = {name: (before[name], after[name]) for name in _FIELDS if before[name] != after[name]}
    if not changed:
        return Update(patient, {})
    db.flush()
    old = {name: pair[0] for name, pair in changed.items()}
    new = {name: pair[1] for name, pair in changed.items()}
    record(
        db,
        user,
        "patient_updated",
        entity="patient",
        entity_id=patient.id,
        old=old,
        new=new,
        reason=reason,
    )
    parameters = sorted(PARAMETER_FIELDS & set(changed))
    if parameters:
        record(
            db,
            user,
            "parameter_changed",
            entity="patient",
            entity_id=patient.id,
            old={name: old[name] for name in parameters},
            new={name: new[name] for name in parameters},
            reason=reason,
        )
    return Update(patient, changed)


def running_session(db: Session, patient_id: int) -> TherapySession | None:
    """The patient's session that is running on a rig now, if any."""
    query = (
        select(TherapySession)
        .where(TherapySession.patient_id == patient_id)
        .where(TherapySession.state == SessionState.RUNNING.value)
        .order_by(TherapySession.started_at.desc())
        .limit(1)
    )
    return db.scalar(query)


def set_archived(db: Session, user: User, patient: Patient, archived: bool) -> Patient:
    """Archive (instead of deleting) or bring back a patient."""
    if patient.archived == archived:
        state = "archived" if archived else "not archived"
        raise conflict(f"patient {patient.code!r} is already {state}")
    if archived and running_session(db, patient.id) is not None:
        raise conflict(f"patient {patient.code!r} has a running session; end it first")
    patient.archived = archived
    db.flush()
    action = "patient_archived" if archived else "patient_unarchived"
    record(
        db,
        user,
        action,
        entity="patient",
        entity_id=patient.id,
        old={"archived": not archived},
        new={"archived": archived},
    )
    return patient
