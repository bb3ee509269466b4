"""The recommended next ``a_h`` with the therapist's approvals: evidence counts once.

:func:`server.sessions.progress.recommend_a_h` reads a patient's finished sessions. An
approved change rests on sessions run at the old ``a_h``; here, after an approval, only the
sessions started after it count, so the next recommendation needs new sessions at the new
``a_h`` (as a dismissal lasts until new sessions change the recommendation). Without this the
same three sessions at 5.0 cm recommended 5.5, then 6.0, then 6.5 cm, one approval after
another.

An approval is audited once, as ``recommendation_approved`` (who, when, ``a_h`` before and
after in m, the sessions it rested on), beside the ``parameter_changed`` row of the change
itself.
"""

from __future__ import annotations

from datetime import UTC, datetime, tzinfo
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.audit.models import AuditEntry
from server.patients.models import Patient

__all__ = ["APPROVED", "approval_of", "last_approval", "recommendation"]

#: The audit action of an approved recommendation.
APPROVED = "recommendation_approved"
_BEFORE = "before the last approval"


def last_approval(db: Session, patient_id: int) -> AuditEntry | None:
    """The patient's newest ``recommendation_approved`` audit row, if any."""
    return db.scalars(
        select(AuditEntry)
        .where(
            AuditEntry.action == APPROVED,
            AuditEntry.entity == "patient",
            AuditEntry.entity_id == str(patient_id),
        )
        .order_by(AuditEntry.id.desc())
        .limit(1)
    ).first()


def approval_of(entry: AuditEntry | None) -> dict[str, Any] | None:
    """``{"at", "username", "a_h_before", "a_h_after"}`` of an approval row (m), or ``None``."""
    if entry is None or entry.new is None:
        return None
    return {
        "at": entry.at.isoformat(),
        "username": entry.username,
        "a_h_before": entry.new.get("a_h_before"),
        "a_h_after": entry.new.get("recommended_a_h"),
    }


def _started_after(entry: dict[str, Any], when: datetime) -> bool:
    started = entry.get("started_at")
    if not started:
        return False
    try:
        at = datetime.fromisoformat(str(started))
    except ValueError:
        return False
    at = at if at.tzinfo else at.replace(tzinfo=UTC)
    return at > (when if when.tzinfo else when.replace(tzinfo=UTC))


def recommendation(
    db: Session, patient: Patient, zone: tzinfo = UTC
) -> tuple[list[dict[str, Any]], dict[str, Any], float]:
    """``(history, recommendation, current a_h in m)`` as
    :func:`server.sessions.service.recommendation`, except that after an approval only the
    sessions started after it count (the history itself is whole: the progress charts show
    every session, numbered as always)."""
    from server.sessions import progress
    from server.sessions.service import recommendation as over_all

    history, rec, current = over_all(db, patient, zone)
    approval = last_approval(db, patient.id)
    if approval is None:
        return history, rec, current
    # Sessions before the approval stay in place (a session keeps its number in the reason)
    # but are not finished sessions for the rule.
    counted = [h if _started_after(h, approval.at) else {**h, "state": _BEFORE} for h in history]
    rec = progress.recommend_a_h(counted, current, zone=zone)
    new = [h for h in counted if h.get("state") != _BEFORE]
    finished = sum(1 for h in new if progress.counts(h))
    needed = progress._WIDEN_WINDOW
    if finished < needed:
        before = (approval.new or {}).get("a_h_before")
        day = approval.at.astimezone(zone)
        cm = progress._cm
        change = f" ({cm(before)} → {cm(current)})" if before is not None else ""
        rec["reason"] = (
            f"Keep a_h at {progress._cm(current)}: {approval.username} approved the last "
            f"recommendation{change} on {day.day} {progress._MONTHS[day.month - 1]}; the next "
            f"one needs {needed} new sessions of at least a minute at this a_h ({finished} so "
            "far): the sessions before the approval have been used."
        )
    return history, rec, current
