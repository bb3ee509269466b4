"""Every table, imported in one place for Alembic and for tests."""

from server.audit.models import AuditEntry
from server.auth.models import ApiToken, LoginSession, User
from server.auth.throttle_store import LoginThrottle
from server.bridge.requests import BusRequest
from server.db import Base
from server.display.stored import DisplayPairing
from server.insight.models import LatestWhatIf
from server.patients.models import Patient
from server.rigs.models import Rig
from server.sessions.models import (
    SessionEvent,
    SessionNote,
    SessionParamChange,
    TelemetryChunk,
    TherapySession,
)
from server.stages.models import Stage

__all__ = [
    "ApiToken",
    "AuditEntry",
    "Base",
    "BusRequest",
    "DisplayPairing",
    "LatestWhatIf",
    "LoginSession",
    "LoginThrottle",
    "Patient",
    "Rig",
    "SessionEvent",
    "SessionNote",
    "SessionParamChange",
    "Stage",
    "TelemetryChunk",
    "TherapySession",
    "User",
]
