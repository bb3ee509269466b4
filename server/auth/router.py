"""Sign-in, sign-out, password change, the current user, API tokens and (for admins) users."""

from __future__ import annotations

from collections.abc import Callable
from datetime import timedelta
from typing import Any

import anyio
from fastapi import APIRouter, Request, Response
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import select

from server.audit.service import record
from server.auth import service, stopcap
from server.auth.models import ApiToken, User
from server.auth.schemas import (
    Login,
    LoginOut,
    PasswordChange,
    SessionOut,
    StopCapabilityIn,
    StopCapabilityOut,
    TokenCreate,
    TokenCreated,
    TokenOut,
    UserCreate,
    UserOut,
    UserUpdate,
)
from server.auth.throttle import retry_after_header
from server.db import Database, utcnow
from server.deps import (
    CSRF_COOKIE,
    DB,
    SESSION_COOKIE,
    Admin,
    AppSettings,
    CurrentUser,
    PathId,
    Staff,
)
from server.errors import BAD_CREDENTIALS, THROTTLED, DomainError, invalid, not_found
from server.ops.metrics import AUDIT_SUPPRESSED, LOGIN_FAILURES, LOGIN_THROTTLED
from server.settings import Settings

router = APIRouter(prefix="/api", tags=["auth"])

DEVICE_COOKIE = "rehab_device"
_THROTTLED_DOC = {
    "description": "too many failed sign-ins: wait Retry-After seconds (problem details)"
}


def _guard(request: Request) -> service.LoginGuard:
    """The app's sign-in throttle (made with the app's settings on first use)."""
    state = request.app.state
    guard: service.LoginGuard | None = getattr(state, "login_guard", None)
    if guard is None:
        guard = state.login_guard = service.LoginGuard.of(state.settings, state.db)
    return guard


def _gate(request: Request) -> anyio.CapacityLimiter:
    """At most ``login_concurrency`` password checks at once; the others wait without
    holding a worker thread, so sign-in floods do not starve other requests."""
    state = request.app.state
    limiter: anyio.CapacityLimiter | None = getattr(state, "login_gate", None)
    if limiter is None:
        limiter = state.login_gate = anyio.CapacityLimiter(state.settings.login_concurrency)
    return limiter


def _set_session_cookies(
    response: Response, settings: Settings, raw: str, csrf: str, username: str | None
) -> None:
    max_age = int(settings.session_hours * 3600)
    common: dict[str, Any] = {"secure": settings.cookie_secure, "samesite": "strict", "path": "/"}
    response.set_cookie(SESSION_COOKIE, raw, max_age=max_age, httponly=True, **common)
    response.set_cookie(CSRF_COOKIE, csrf, max_age=max_age, httponly=False, **common)
    if username is not None:
        device = service.device_cookie(settings.secret_key.get_secret_value(), username)
        days = int(settings.device_cookie_days * 86400)
        response.set_cookie(DEVICE_COOKIE, device, max_age=days, httponly=True, **common)


def _new_session(db: DB, user: User, settings: Settings) -> tuple[LoginOut, str]:
    row, raw = service.start_session(db, user, settings.session_hours)
    csrf = service.csrf_token(settings.secret_key.get_secret_value(), raw)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=csrf,
                    expires_at=row.expires_at), raw  # fmt: skip


def _client(request: Request) -> str:
    return request.client.host if request.client is not None else "unknown"


@router.post(
    "/auth/login",
    response_model=LoginOut,
    responses={401: {"description": "wrong username or password"}, 429: _THROTTLED_DOC},
)
async def login(body: Login, request: Request, response: Response) -> LoginOut:
    """Check the password; set the http-only session cookie, the CSRF cookie and the
    browser's device cookie. Failed attempts are throttled per account, per browser and
    per address with exponential backoff (429 with ``Retry-After``, the password unchecked)."""
    settings: Settings = request.app.state.settings
    secret = settings.secret_key.get_secret_value()
    guard, address = _guard(request), _client(request)
    key = service.device_key(secret, body.username, request.cookies.get(DEVICE_COOKIE))
    key = key or guard.account_key(body.username)
    # The throttle may be in the database (every replica's): read and written off the loop.
    await run_in_threadpool(_refuse_if_throttled, guard, key, address)
    database: Database = request.app.state.db

    def attempt() -> tuple[LoginOut, str] | None:
        # The password check reads only; the sign-in is written in a short writer
        # transaction of its own, so the argon2 work never holds the database's write lock.
        with database.sessions() as db:
            user = service.authenticate(db, body.username, body.password)
            if user is None:
                return None
            user_id = user.id
        with database.writer() as db:
            found = db.get(User, user_id)
            if found is None or not found.active:
                return None
            out = _new_session(db, found, settings)
            record(db, found, "login", entity="user", entity_id=user_id, new={"address": address})
            db.commit()
            return out

    async with _gate(request):
        # Again: the failures of the attempts queued before this one count, so a flood of
        # simultaneous guesses is cut off at the free allowance, not after it has all run.
        await run_in_threadpool(_refuse_if_throttled, guard, key, address)
        result = await run_in_threadpool(attempt)
        # Counted before the next turn.
        block = await run_in_threadpool(guard.failed, key, address) if result is None else 0.0
    if result is None:
        LOGIN_FAILURES.inc()
        await run_in_threadpool(_audit_failure, request, body.username, address, block)
        raise DomainError(401, "wrong username or password", type=BAD_CREDENTIALS)
    await run_in_threadpool(guard.succeeded, key)
    out, raw = result
    _set_session_cookies(response, settings, raw, out.csrf_token, body.username)
    return out


def _refuse_if_throttled(guard: service.LoginGuard, key: str, address: str) -> None:
    """A 429 with ``Retry-After`` while the account (or browser) or the address is blocked."""
    wait, scope = guard.retry_after(key, address)
    if wait > 0:
        LOGIN_THROTTLED.labels(scope=scope).inc()
        raise DomainError(
            429,
            f"too many failed sign-ins from this {scope}; try again in "
            f"{retry_after_header(wait)} s",
            type=THROTTLED,
            headers={"Retry-After": retry_after_header(wait)},
            extra={"retry_after_s": round(wait, 1)},
        )


def _audit_failure(request: Request, username: str, address: str, block: float) -> None:
    """One ``login_failed`` row, within the audit rate limit (per address and overall). A
    name that is no user's is not stored (it is often a password typed in the wrong field)."""
    allowed = _guard(request).audit.take(address)
    if allowed is None:
        AUDIT_SUPPRESSED.inc()
        return
    database: Database = request.app.state.db
    with database.writer() as db:
        user_id = db.scalar(select(User.id).where(User.username == username))
        new: dict[str, Any] = {"address": address[:64], "known_user": user_id is not None}
        if block > 0:
            new["blocked_s"] = round(block, 1)
        if allowed:
            new["suppressed_before"] = allowed
        record(db, None, "login_failed", entity="user",
               entity_id=user_id if user_id is not None else "unknown", new=new)  # fmt: skip
        db.commit()


@router.post("/auth/logout", status_code=204)
def logout(response: Response, user: CurrentUser, db: DB) -> Response:
    """End every sign-in of the current user on the server (every browser), and clear the
    cookies. An old cookie is refused from now on."""
    ended = service.end_sessions(db, user.id, "signed out")
    record(db, user, "logout", entity="user", entity_id=user.id, new={"sessions_ended": ended})
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    response.status_code = 204
    return response


@router.post("/auth/stop-capability", response_model=StopCapabilityOut)
def stop_capability(
    body: StopCapabilityIn, request: Request, user: Staff, db: DB, settings: AppSettings
) -> StopCapabilityOut:
    """A stop-only capability for the rigs a page shows (``server.auth.stopcap``): after
    this browser sign-in ends (signed out here or elsewhere, expired), the page can still
    press those rigs' emergency stop for ``lifetime_s``, and nothing else. A browser
    sign-in only (a script's token does not end under it); unknown rigs are a 404."""
    from datetime import UTC, datetime

    from server.rigs.models import Rig

    raw = request.cookies.get(SESSION_COOKIE)
    if not raw or request.headers.get("authorization"):
        raise DomainError(403, "a stop-only capability is for a browser sign-in")
    row, _ = service.session_user(db, raw)
    for rig_id in body.rig_ids:
        if db.get(Rig, rig_id) is None:
            raise not_found(f"rig {rig_id!r}")
    token, cap = stopcap.issue(
        settings.secret_key.get_secret_value(),
        user_id=user.id,
        username=user.username,
        sign_in=row.id,
        rigs=body.rig_ids,
    )
    return StopCapabilityOut(
        token=token,
        rig_ids=list(cap.rigs),
        expires_at=datetime.fromtimestamp(cap.expires, UTC),
        lifetime_s=stopcap.LIFETIME_S,
    )


@router.get("/auth/me", response_model=UserOut)
def me(user: CurrentUser) -> User:
    return user


@router.get("/auth/session", response_model=SessionOut)
def current_session(request: Request, user: CurrentUser, db: DB, settings: AppSettings) -> Any:
    """The current browser sign-in: its user, CSRF token and expiry (401 for a bearer token
    or an ended sign-in)."""
    raw = request.cookies.get(SESSION_COOKIE)
    if not raw or request.headers.get("authorization"):
        raise DomainError(401, "not signed in with a browser session")
    row, _ = service.session_user(db, raw)
    return SessionOut(
        user=UserOut.model_validate(user),
        csrf_token=service.csrf_token(settings.secret_key.get_secret_value(), raw),
        expires_at=row.expires_at,
    )


@router.post("/auth/password", response_model=LoginOut)
def change_password(
    body: PasswordChange, request: Request, response: Response, user: CurrentUser, db: DB,
    settings: AppSettings,
) -> LoginOut:  # fmt: skip
    """Change one's own password: every sign-in of the user ends; this browser gets a new
    one (new cookies and CSRF token)."""
    if not service.verify_password(user.password_hash, body.current_password):
        raise invalid("the current password is wrong", field="current_password")
    service.check_password(body.new_password, user.username, user.full_name,
                           settings.password_min_length)  # fmt: skip
    user.password_hash = service.hash_password(body.new_password)
    ended = service.end_sessions(db, user.id, "password changed")
    record(db, user, "password_changed", entity="user", entity_id=user.id,
           new={"sessions_ended": ended})  # fmt: skip
    out, raw = _new_session(db, user, settings)
    _set_session_cookies(response, settings, raw, out.csrf_token, None)
    return out


@router.get("/auth/tokens", response_model=list[TokenOut])
def list_tokens(user: CurrentUser, db: DB) -> list[ApiToken]:
    return list(db.scalars(select(ApiToken).where(ApiToken.user_id == user.id)))


@router.post("/auth/tokens", response_model=TokenCreated, status_code=201)
def create_token(body: TokenCreate, user: CurrentUser, db: DB) -> TokenCreated:
    """A bearer token for scripts, acting as the current user; optionally expiring."""
    expires = utcnow() + timedelta(days=body.expires_in_days) if body.expires_in_days else None
    token, raw = service.create_api_token(db, user, body.name, expires)
    new = {"name": body.name, "expires_at": expires.isoformat() if expires else None}
    record(db, user, "token_created", entity="api_token", entity_id=token.id, new=new)
    return TokenCreated(**TokenOut.model_validate(token).model_dump(), token=raw)


@router.delete("/auth/tokens/{token_id}", status_code=204)
def revoke_token(token_id: PathId, user: CurrentUser, db: DB) -> Response:
    token = db.get(ApiToken, token_id)
    if token is None or token.user_id != user.id:
        raise not_found("token")
    token.revoked = True
    record(db, user, "token_revoked", entity="api_token", entity_id=token_id)
    return Response(status_code=204)


@router.get("/users", response_model=list[UserOut])
def list_users(_: Admin, db: DB) -> list[User]:
    return list(db.scalars(select(User).order_by(User.username)))


@router.post("/users", response_model=UserOut, status_code=201)
def create_user(body: UserCreate, admin: Admin, db: DB, settings: AppSettings) -> User:
    user = service.create_user(db, body.username, body.password, body.role.value,
                               body.full_name, min_length=settings.password_min_length)  # fmt: skip
    record(
        db,
        admin,
        "user_created",
        entity="user",
        entity_id=user.id,
        new={"username": user.username, "role": user.role},
    )
    return user


#: What an admin's change ends the user's sign-ins for.
_ENDS_SESSIONS: dict[str, Callable[[User, Any], bool]] = {
    "deactivated": lambda user, body: body.active is False and user.active,
    "role changed": lambda user, body: body.role is not None and body.role.value != user.role,
    "password reset": lambda user, body: body.password is not None,
}


@router.patch("/users/{user_id}", response_model=UserOut)
def update_user(
    user_id: PathId, body: UserUpdate, admin: Admin, db: DB, settings: AppSettings
) -> User:
    """Change a user's role, name, activity or password; a deactivation, a role change or a
    new password ends every sign-in of that user."""
    user = db.get(User, user_id)
    if user is None:
        raise not_found("user")
    old = {"role": user.role, "active": user.active, "full_name": user.full_name}
    ends = [reason for reason, applies in _ENDS_SESSIONS.items() if applies(user, body)]
    if body.password is not None:
        service.check_password(body.password, user.username, body.full_name or user.full_name,
                               settings.password_min_length)  # fmt: skip
        user.password_hash = service.hash_password(body.password)
    for key, value in body.model_dump(exclude_none=True, exclude={"password"}).items():
        setattr(user, key, value.value if hasattr(value, "value") else value)
    ended = service.end_sessions(db, user.id, ends[0]) if ends else 0
    new: dict[str, Any] = {"role": user.role, "active": user.active, "full_name": user.full_name}
    if body.password is not None:
        new["password"] = "reset"
    if ends:
        new["sessions_ended"] = ended
    record(db, admin, "user_updated", entity="user", entity_id=user.id, old=old, new=new)
    return user
