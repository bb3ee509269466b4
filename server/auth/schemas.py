"""Request and response bodies of the auth endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field
from pydantic.config import JsonDict

from server.auth.models import Role
from server.auth.service import MIN_PASSWORD
from server.inputs import PASSWORD_SCHEMA, RIG_ID_PATTERN, Line, Name, StrictBool, worded

#: Usernames: letters, digits and ``_ . @ -``.
USERNAME_PATTERN = worded(
    r"^[A-Za-z0-9_.@-]+$", "may hold only letters, digits, '.', '@', '-' and '_' (no spaces)"
)


#: What a new password must be beyond its length (server.auth.passwords: not common, not
#: repetitive or sequential, not the user's name); the length is the default of
#: ``password_min_length``.
NEW_PASSWORD = (
    f"at least {MIN_PASSWORD} characters (the default of the password_min_length setting); "
    "not a common password, not repetitive or sequential, not the username or full name "
    "(NIST SP 800-63B; see docs/server.md)"
)


#: The document states the default minimum; the service checks the configured one (with
#: its own message), so a clinic that sets ``password_min_length`` lower is not refused here.
NEW_PASSWORD_SCHEMA: JsonDict = {**PASSWORD_SCHEMA, "minLength": MIN_PASSWORD}


class Login(BaseModel):
    model_config = ConfigDict(extra="forbid")
    username: Annotated[str, Name(64)]
    password: str = Field(min_length=1, max_length=256, json_schema_extra=PASSWORD_SCHEMA)


class UserOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    username: str
    full_name: str
    role: Role
    active: bool


class UserCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    username: Annotated[str, Name(64, pattern=USERNAME_PATTERN)]
    password: str = Field(
        min_length=1,
        max_length=256,
        description=NEW_PASSWORD,
        json_schema_extra=NEW_PASSWORD_SCHEMA,
    )
    role: Role
    full_name: Annotated[str, Line(200, visible=True)] = ""


class UserUpdate(BaseModel):
    """Changing the role, deactivating or setting a new password ends every sign-in of the
    user."""

    model_config = ConfigDict(extra="forbid")
    role: Role | None = None
    active: StrictBool | None = None
    full_name: Annotated[str, Line(200, visible=True)] | None = None
    password: str | None = Field(
        default=None,
        min_length=1,
        max_length=256,
        description=NEW_PASSWORD,
        json_schema_extra=NEW_PASSWORD_SCHEMA,
    )


class PasswordChange(BaseModel):
    model_config = ConfigDict(extra="forbid")
    current_password: str = Field(min_length=1, max_length=256, json_schema_extra=PASSWORD_SCHEMA)
    new_password: str = Field(
        min_length=1,
        max_length=256,
        description=NEW_PASSWORD,
        json_schema_extra=NEW_PASSWORD_SCHEMA,
    )


class TokenCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: Annotated[str, Name(100)]
    expires_in_days: int | None = Field(
        default=None, strict=True, ge=1, le=3650, description="null: the token never expires"
    )


class TokenOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    prefix: str
    created_at: datetime
    last_used_at: datetime | None = Field(description="updated at most every few minutes")
    expires_at: datetime | None
    revoked: bool


class TokenCreated(TokenOut):
    token: str = Field(description="shown once; store it now")


class LoginOut(BaseModel):
    user: UserOut
    csrf_token: str = Field(description="send it as X-CSRF-Token on every change")
    expires_at: datetime


class SessionOut(LoginOut):
    """The current sign-in (for a page reloaded without the login answer)."""


class StopCapabilityIn(BaseModel):
    """The rigs a page shows running, whose emergency stop it must keep."""

    model_config = ConfigDict(extra="forbid")
    rig_ids: list[Annotated[str, Name(64, pattern=RIG_ID_PATTERN)]] = Field(
        min_length=1, max_length=64, description="rigs the capability covers"
    )


class StopCapabilityOut(BaseModel):
    """A stop-only capability: send it as ``X-Stop-Capability`` to
    ``POST /api/rigs/{id}/estop`` (or a session's e-stop) once the sign-in has ended.
    It allows nothing else; keep it in the page's memory only."""

    token: str
    rig_ids: list[str]
    expires_at: datetime
    lifetime_s: float
