"""The audit trail, readable and never editable."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict
from sqlalchemy import select

from server.audit.models import AuditEntry
from server.deps import DB, MAX_ID, Therapist
from server.errors import DomainError
from server.inputs import QUERY_TEXT, ZONED_PATTERN, IsoDateTime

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
    entity: str | None = Query(default=None, max_length=32, json_schema_extra=QUERY_TEXT),
    entity_id: str | None = Query(default=None, max_length=64, json_schema_extra=QUERY_TEXT),
    action: str | None = Query(default=None, max_length=64, json_schema_extra=QUERY_TEXT),
    username: str | None = Query(
        default=None, max_length=64, description="who acted", json_schema_extra=QUERY_TEXT
    ),
    since: IsoDateTime | None = Query(
        default=None,
        description="rows at or after (ISO 8601 with a time zone; before until)",
        json_schema_extra={"format": "date-time", "pattern": ZONED_PATTERN},
    ),
    until: IsoDateTime | None = Query(
        default=None,
        description="rows before (ISO 8601 with a time zone; after since)",
        json_schema_extra={"format": "date-time", "pattern": ZONED_PATTERN},
    ),
    before_id: int | None = Query(
        default=None,
        ge=1,
        le=MAX_ID,
        description="rows older than this id (the next page: the last id)",
    ),
    limit: int = Query(default=200, ge=1, le=5000),
) -> list[AuditEntry]:
    """Newest first: who changed which parameter, when, old → new, and why. Page with
    ``before_id`` = the last row's id (stable while new rows arrive)."""
    for name, value in (("since", since), ("until", until)):
        if value is not None and value.tzinfo is None:
            raise DomainError(422, f"{name} needs a time zone (e.g. 2026-12-15T08:00:00Z)")
    if since is not None and until is not None and since >= until:
        raise DomainError(422, "since must be before until")
    query = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit)
    if username:
        query = query.where(AuditEntry.username == username)
    if since is not None:
        query = query.where(AuditEntry.at >= since)
    if until is not None:
        query = query.where(AuditEntry.at < until)
    if before_id is not None:
        query = query.where(AuditEntry.id < before_id)
    if entity:
        query = query.where(AuditEntry.entity == entity)
    if entity_id:
        query = query.where(AuditEntry.entity_id == entity_id)
    if action:
        query = query.where(AuditEntry.action == action)
    return list(db.scalars(query))
