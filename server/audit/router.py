"""The audit trail, readable and never editable."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict
from sqlalchemy import select

from server.audit.models import AuditEntry
from server.deps import DB, Therapist

router = APIRouter(prefix="/api", tags=["audit"])


class AuditOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    at: datetime
    username: str
    action: str
    entity: str
    entity_id: str
    old: dict[str, Any] | None
    new: dict[str, Any] | None
    reason: str


@router.get("/audit", response_model=list[AuditOut])
def list_audit(
    _: Therapist,
    db: DB,
    entity: str | None = Query(default=None, max_length=32),
    entity_id: str | None = Query(default=None, max_length=64),
    action: str | None = Query(default=None, max_length=64),
    limit: int = Query(default=200, ge=1, le=5000),
) -> list[AuditEntry]:
    """Newest first: who changed which parameter, when, old → new, and why."""
    query = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
    if entity:
        query = query.where(AuditEntry.entity == entity)
    if entity_id:
        query = query.where(AuditEntry.entity_id == entity_id)
    if action:
        query = query.where(AuditEntry.action == action)
    return list(db.scalars(query))
