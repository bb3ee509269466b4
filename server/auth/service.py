"""Passwords (argon2 and the NIST SP 800-63B rule), browser sign-ins held on the server, their
CSRF tokens, API tokens, and the sign-in throttle of one app.

A browser sign-in is a random token in the http-only ``rehab_session`` cookie; the database
keeps its SHA-256 in ``login_sessions``. Logout, a password change or reset, a role change and
a deactivation end every sign-in of that user at once. The CSRF token is an HMAC of the
session token, so it is bound to that one sign-in.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from server.auth.models import ApiToken, LoginSession, Role, User
from server.auth.passwords import problem_with
from server.auth.throttle import Backoff, TokenBucket
from server.auth.throttle_store import StoredBackoff
from server.db import Database, utcnow
from server.errors import SESSION_EXPIRED, DomainError, conflict, invalid
from server.ops.metrics import SESSIONS_ENDED
from server.settings import Settings

#: argon2id, 64 MiB, 3 passes (argon2-cffi's defaults, above OWASP's minimum), on one lane: a
#: password check keeps to one core, so sign-ins never take every core from the API and the
#: bridge (``login_concurrency`` checks run at once).
_HASHER = PasswordHasher(parallelism=1)
#: The default minimum length (``Settings.password_min_length``).
MIN_PASSWORD = 15
#: Ended or expired sign-ins are deleted this long after, at the user's next sign-in.
KEEP_ENDED = timedelta(days=30)


def hash_password(password: str) -> str:
    return _HASHER.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    try:
        return _HASHER.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def check_password(
    password: str, username: str, full_name: str = "", min_length: int = MIN_PASSWORD
) -> None:
    """:class:`DomainError` 422 naming what is wrong with ``password`` for this user."""
    problem = problem_with(password, username=username, full_name=full_name,
                           min_length=min_length)  # fmt: skip
    if problem:
        raise invalid(problem, field="password")


def create_user(
    db: Session,
    username: str,
    password: str,
    role: str,
    full_name: str = "",
    *,
    min_length: int = MIN_PASSWORD,
) -> User:
    """A new active user; :class:`DomainError` for a taken name, weak password or bad role."""
    if role not in {r.value for r in Role}:
        raise invalid(f"role {role!r} must be one of admin, therapist, engineer", field="role")
    check_password(password, username, full_name, min_length)
    if db.scalar(select(User).where(User.username == username)) is not None:
        raise conflict(f"user {username!r} already exists")
    user = User(
        username=username, password_hash=hash_password(password), role=role, full_name=full_name
    )
    db.add(user)
    db.flush()
    return user


def authenticate(db: Session, username: str, password: str) -> User | None:
    user = db.scalar(select(User).where(User.username == username))
    if user is None or not user.active:
        hash_password(password)  # same work either way: no user enumeration by timing
        return None
    return user if verify_password(user.password_hash, password) else None


def _sign(secret: str, message: str) -> str:
    return hmac.new(secret.encode(), message.encode(), hashlib.sha256).hexdigest()


def _token_hash(raw: str) -> str:
    return hashlib.sha256(raw.encode()).hexdigest()


# --- browser sign-ins -----------------------------------------------------------------------


def start_session(db: Session, user: User, hours: float) -> tuple[LoginSession, str]:
    """A new sign-in of ``user`` for ``hours``; the raw cookie value is returned once."""
    now = utcnow()
    db.execute(
        delete(LoginSession).where(
            LoginSession.user_id == user.id, LoginSession.expires_at < now - KEEP_ENDED
        )
    )
    raw = secrets.token_urlsafe(32)
    row = LoginSession(
        user_id=user.id,
        token_hash=_token_hash(raw),
        created_at=now,
        last_seen_at=now,
        expires_at=now + timedelta(hours=hours),
    )
    db.add(row)
    db.flush()
    return row, raw


def csrf_token(secret: str, raw_session: str) -> str:
    """The CSRF token of one sign-in (an HMAC of its cookie value)."""
    return _sign(secret, "csrf:" + raw_session)


def session_user(db: Session, raw: str) -> tuple[LoginSession, User]:
    """The sign-in and user of a session cookie, or a 401 (``type`` session-expired) saying
    why it no longer works. Reads only (see :func:`touch_due`)."""
    row = db.scalar(select(LoginSession).where(LoginSession.token_hash == _token_hash(raw)))
    now = utcnow()
    why = None
    if row is None:
        why = "unknown"
    elif row.ended_at is not None:
        why = row.end_reason or "ended"
    elif row.expires_at <= now:
        why = "expired"
    user = db.get(User, row.user_id) if row is not None else None
    if why is None and (user is None or not user.active):
        why = "deactivated"
    if why is not None or row is None or user is None:
        raise DomainError(
            401,
            f"your sign-in has ended ({why}); sign in again",
            type=SESSION_EXPIRED,
            extra={"reason": why},
        )
    return row, user


def touch_due(last: datetime | None, every_s: float) -> bool:
    """Whether a ``last_seen_at`` / ``last_used_at`` of ``last`` is due to be rewritten: at
    most every ``every_s`` seconds, so reads do not write on every request."""
    return last is None or (utcnow() - last).total_seconds() >= every_s


def end_sessions(db: Session, user_id: int, reason: str) -> int:
    """End every open sign-in of the user; how many were open."""
    result = db.execute(
        update(LoginSession)
        .where(LoginSession.user_id == user_id, LoginSession.ended_at.is_(None))
        .values(ended_at=utcnow(), end_reason=reason[:32])
        .execution_options(synchronize_session=False)
    )
    ended = int(getattr(result, "rowcount", 0) or 0)
    if ended:
        SESSIONS_ENDED.labels(reason=reason[:32]).inc(ended)
    return ended


def device_cookie(secret: str, username: str) -> str:
    """A signed value naming a browser that signed in as ``username``."""
    nonce = secrets.token_urlsafe(12)
    return f"{nonce}.{_sign(secret, f'device:{username.casefold()}:{nonce}')}"


def device_key(secret: str, username: str, cookie: str | None) -> str | None:
    """The throttle key of a valid device cookie for ``username``, else ``None``."""
    if not cookie or cookie.count(".") != 1:
        return None
    nonce, signature = cookie.split(".")
    expected = _sign(secret, f"device:{username.casefold()}:{nonce}")
    return f"device:{nonce}" if hmac.compare_digest(expected, signature) else None


# --- API tokens -----------------------------------------------------------------------------


def create_api_token(
    db: Session, user: User, name: str, expires_at: datetime | None = None
) -> tuple[ApiToken, str]:
    """A new bearer token (optionally expiring); the raw value is returned once and never
    stored."""
    raw = "rhb_" + secrets.token_urlsafe(32)
    token = ApiToken(
        user_id=user.id,
        name=name,
        prefix=raw[:12],
        token_hash=_token_hash(raw),
        expires_at=expires_at,
    )
    db.add(token)
    db.flush()
    return token, raw


def api_token_user(db: Session, raw: str) -> tuple[ApiToken, User]:
    """The token and user of a bearer token, or a 401 saying why not. Reads only (see
    :func:`touch_due`)."""
    token = db.scalar(select(ApiToken).where(ApiToken.token_hash == _token_hash(raw)))
    if token is None or token.revoked:
        raise DomainError(401, "invalid or revoked API token")
    if token.expires_at is not None and token.expires_at <= utcnow():
        raise DomainError(401, "the API token has expired", type=SESSION_EXPIRED)
    if not token.user.active:
        raise DomainError(401, "the API token's user is deactivated")
    return token, token.user


def require_role(user: User, *roles: Role) -> None:
    """Admins may do everything; everyone else needs one of ``roles``."""
    if user.role == Role.ADMIN.value or user.role in {r.value for r in roles}:
        return
    needed = " or ".join(r.value for r in roles) if roles else "admin"
    raise DomainError(403, f"this needs the role {needed}")


# --- the sign-in throttle of one app --------------------------------------------------------


@dataclass
class LoginGuard:
    """Backoff per account, per browser that signed in before, per address; the rate limit
    of failed-sign-in audit rows (see ``server.auth.throttle``)."""

    accounts: Backoff
    addresses: Backoff
    audit: TokenBucket

    @classmethod
    def of(cls, settings: Settings, db: Database | None = None) -> LoginGuard:
        """The throttle of an app: its backoff in ``db`` (every replica shares it,
        ``server.auth.throttle_store``), or in this process's memory without one."""

        def backoff(free: int) -> Backoff:
            base, most = settings.login_backoff_base_s, settings.login_backoff_max_s
            forget = settings.login_forget_s
            if db is not None:
                return StoredBackoff(db, free=free, base_s=base, max_s=most, forget_s=forget)
            return Backoff(free=free, base_s=base, max_s=most, forget_s=forget)

        return cls(
            accounts=backoff(settings.login_free_failures_account),
            addresses=backoff(settings.login_free_failures_address),
            audit=TokenBucket(
                burst=settings.failed_login_audit_burst,
                per_s=settings.failed_login_audit_per_minute / 60.0,
                overall_burst=settings.failed_login_audit_overall_burst,
                overall_per_s=settings.failed_login_audit_overall_per_minute / 60.0,
            ),
        )

    @staticmethod
    def account_key(username: str) -> str:
        return "account:" + username.casefold()

    def retry_after(self, account: str, address: str) -> tuple[float, str]:
        """Seconds to wait (0: go ahead) and what is throttled (account or address)."""
        by_account = self.accounts.retry_after(account)
        by_address = self.addresses.retry_after("address:" + address)
        return (by_account, "account") if by_account >= by_address else (by_address, "address")

    def failed(self, account: str, address: str) -> float:
        """Count a failure; the longest block it caused, s."""
        return max(self.accounts.failure(account), self.addresses.failure("address:" + address))

    def succeeded(self, account: str) -> None:
        self.accounts.success(account)
