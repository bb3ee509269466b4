"""Bodies of the session endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from controller.protocol import Exercise


class SessionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    patient_id: int = Field(ge=1, le=2**31 - 1)
    rig_id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    exercise: Exercise = Field(default_factory=Exercise)
    start: bool = True


class SessionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: str
    patient_id: int
    patient_code: str | None = None
    patient_name: str | None = None
    rig_id: str
    exercise: dict[str, Any]
    params: dict[str, Any]
    state: str
    reason: str
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    first_seq: int | None
    last_seq: int | None
    samples_stored: int
    gaps_filled: int
    metrics: dict[str, Any] | None
    created_by: str


class EventOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    kind: str
    seq: int
    t: float
    detail: str
    snapshot: dict[str, Any]
    received_at: datetime


class SessionDetail(SessionOut):
    events: list[EventOut] = Field(default_factory=list)


class Reason(BaseModel):
    model_config = ConfigDict(extra="forbid")
    reason: str = Field(default="", max_length=500)


class CommandResult(BaseModel):
    accepted: bool
    reason: str
    state: str
    session: SessionOut | None = None
