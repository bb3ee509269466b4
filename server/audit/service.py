"""Writing to the audit trail (inside the caller's unit of work)."""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from server.audit.models import AuditEntry
from server.auth.models import User


def record(
    db: Session,
    user: User | None,
    action: str,
    *,
    entity: str = "",
    entity_id: str | int = "",
    old: dict[str, Any] | None = None,
    new: dict[str, Any] | None = None,
    reason: str = "",
) -> AuditEntry:
    """Append one entry: who (``user``), what (``action`` on ``entity``), old → new, why."""
    entry = AuditEntry(
        user_id=user.id if user is not None else None,
        username=user.username if user is not None else "",
        action=action,
        entity=entity,
        entity_id=str(entity_id),
        old=old,
        new=new,
        reason=reason[:500],
    )
    db.add(entry)
    return entry
