"""Request dependencies: the unit of work, the authenticated user, role checks.

Browser requests authenticate with the ``rehab_session`` cookie (http-only, SameSite=strict)
and must echo the ``rehab_csrf`` cookie in an ``X-CSRF-Token`` header on every request that
changes something. Scripts send ``Authorization: Bearer rhb_…`` and need no CSRF token.
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session

from server.auth.models import Role, User
from server.auth.service import read_session, require_role, user_for_api_token
from server.errors import DomainError
from server.settings import Settings

#: Largest id a database integer column holds on every backend (PostgreSQL INTEGER).
MAX_ID = 2**31 - 1
#: A database id in a path: positive and within the column's range, else a 422.
PathId = Annotated[int, Path(ge=1, le=MAX_ID)]

SESSION_COOKIE = "rehab_session"
CSRF_COOKIE = "rehab_csrf"
CSRF_HEADER = "x-csrf-token"
_SAFE = {"GET", "HEAD", "OPTIONS"}


def get_settings_dep(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def get_db(request: Request) -> Iterator[Session]:
    yield from request.app.state.db.unit_of_work()


DB = Annotated[Session, Depends(get_db)]
AppSettings = Annotated[Settings, Depends(get_settings_dep)]


def current_user(request: Request, db: DB, settings: AppSettings) -> User:
    """The authenticated user, or 401; a cookie-authenticated change without the CSRF
    token is 403."""
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        user = user_for_api_token(db, header[7:].strip())
        if user is None:
            raise DomainError(401, "invalid or revoked API token")
        return user
    token = request.cookies.get(SESSION_COOKIE)
    if not token:
        raise DomainError(401, "not signed in")
    user_id = read_session(settings.secret_key.get_secret_value(), token)
    found = db.get(User, user_id) if user_id is not None else None
    if found is None or not found.active:
        raise DomainError(401, "session expired; sign in again")
    if request.method not in _SAFE:
        expected = request.cookies.get(CSRF_COOKIE, "")
        sent = request.headers.get(CSRF_HEADER, "")
        if not expected or not hmac.compare_digest(expected, sent):
            raise DomainError(403, "missing or wrong CSRF token (X-CSRF-Token header)")
    return found


CurrentUser = Annotated[User, Depends(current_user)]


def role(*roles: Role) -> Callable[[User], User]:
    """A dependency that lets through admins and the given roles."""

    def check(user: CurrentUser) -> User:
        require_role(user, *roles)
        return user

    return check


Therapist = Annotated[User, Depends(role(Role.THERAPIST))]
Engineer = Annotated[User, Depends(role(Role.ENGINEER))]
Staff = Annotated[User, Depends(role(Role.THERAPIST, Role.ENGINEER))]
Admin = Annotated[User, Depends(role())]
