"""Therapy sessions, their events and their full-rate telemetry in compact chunks."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import ForeignKey, Index, LargeBinary, String
from sqlalchemy.orm import Mapped, mapped_column, relationship

from server.db import Base, utcnow
from server.patients.models import Patient
from server.sessions.store import CODEC


class SessionState(StrEnum):
    CREATED = "created"
    RUNNING = "running"
    COMPLETED = "completed"
    STOPPED = "stopped"
    ABORTED = "aborted"
    CANCELLED = "cancelled"


class TherapySession(Base):
    __tablename__ = "sessions"

    id: Mapped[str] = mapped_column(String(36), primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id"), index=True)
    rig_id: Mapped[str] = mapped_column(ForeignKey("rigs.id"))
    exercise: Mapped[dict[str, Any]] = mapped_column()
    params: Mapped[dict[str, Any]] = mapped_column()
    state: Mapped[str] = mapped_column(String(16), default=SessionState.CREATED.value)
    reason: Mapped[str] = mapped_column(String(500), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(default=None)
    ended_at: Mapped[datetime | None] = mapped_column(default=None)
    first_seq: Mapped[int | None] = mapped_column(default=None)
    last_seq: Mapped[int | None] = mapped_column(default=None)
    samples_stored: Mapped[int] = mapped_column(default=0)
    gaps_filled: Mapped[int] = mapped_column(default=0)
    metrics: Mapped[dict[str, Any] | None] = mapped_column(default=None)
    created_by: Mapped[str] = mapped_column(String(64), default="")
    patient: Mapped[Patient] = relationship()


class TelemetryChunk(Base):
    """Consecutive samples ``first_seq..last_seq`` of one session, compressed columns."""

    __tablename__ = "telemetry_chunks"
    #: One chunk per first sample of a session: a chunk written twice (two writers, a
    #: replay of what was stored) is the same chunk; the writer inserts it once.
    __table_args__ = (
        Index("uq_telemetry_chunks_session_seq", "session_id", "first_seq", unique=True),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[str] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    first_seq: Mapped[int] = mapped_column()
    last_seq: Mapped[int] = mapped_column()
    n: Mapped[int] = mapped_column()
    t0: Mapped[float] = mapped_column()
    t1: Mapped[float] = mapped_column()
    codec: Mapped[int] = mapped_column(default=CODEC)  # what encode_chunk writes
    data: Mapped[bytes] = mapped_column(LargeBinary)
    summary: Mapped[bytes] = mapped_column(LargeBinary, default=b"")


class SessionEvent(Base):
    """Events the rig reported during a session (safety stops, faults, config changes)."""

    __tablename__ = "session_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[str | None] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True, default=None
    )
    rig_id: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(32))
    seq: Mapped[int] = mapped_column()
    t: Mapped[float] = mapped_column()
    detail: Mapped[str] = mapped_column(String(500), default="")
    snapshot: Mapped[dict[str, Any]] = mapped_column(default=dict)
    received_at: Mapped[datetime] = mapped_column(default=utcnow)


class SessionNote(Base):
    """A therapist's note on a session (free text: health data, shown to therapists only)."""

    __tablename__ = "session_notes"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    author: Mapped[str] = mapped_column(String(64), default="")
    text: Mapped[str] = mapped_column(String(4000))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class SessionParamChange(Base):
    """A live change of region parameters during a session, as the rig applied it: the rig's
    sample ``seq`` and time ``t`` (s) at which it took effect, the parameters then in force."""

    __tablename__ = "session_param_changes"

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), index=True
    )
    seq: Mapped[int] = mapped_column()
    t: Mapped[float] = mapped_column()
    at: Mapped[datetime] = mapped_column(default=utcnow)
    a_h: Mapped[float | None] = mapped_column(default=None)
    params: Mapped[dict[str, Any]] = mapped_column(default=dict)
    user: Mapped[str] = mapped_column(String(100), default="")
    reason: Mapped[str] = mapped_column(String(500), default="")


__all__ = [
    "SessionEvent",
    "SessionNote",
    "SessionParamChange",
    "SessionState",
    "TelemetryChunk",
    "TherapySession",
    "utcnow",
]
