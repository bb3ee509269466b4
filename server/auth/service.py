"""Passwords (argon2), signed browser-session tokens and API tokens."""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.models import ApiToken, Role, User
from server.db import utcnow
from server.errors import DomainError, conflict, invalid

_HASHER = PasswordHasher()
MIN_PASSWORD = 10


def hash_password(password: str) -> str:
    return _HASHER.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    try:
        return _HASHER.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def create_user(db: Session, username: str, password: str, role: str, full_name: str = "") -> User:
    """A new active user; :class:`DomainError` for a taken name, weak password or bad role."""
    if role not in {r.value for r in Role}:
        raise invalid(f"role {role!r} must be one of admin, therapist, engineer")
    if len(password) < MIN_PASSWORD:
        raise invalid(f"the password must have at least {MIN_PASSWORD} characters")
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


def issue_session(secret: str, user_id: int, hours: float) -> str:
    """``user.expiry.nonce.signature`` for the session cookie."""
    expiry = int(time.time() + hours * 3600)
    body = f"{user_id}.{expiry}.{secrets.token_urlsafe(12)}"
    return f"{body}.{_sign(secret, body)}"


def read_session(secret: str, token: str) -> int | None:
    """The user id of a valid, unexpired session token, else ``None``."""
    parts = token.split(".")
    if len(parts) != 4:
        return None
    body, signature = ".".join(parts[:3]), parts[3]
    if not hmac.compare_digest(_sign(secret, body), signature):
        return None
    try:
        user_id, expiry = int(parts[0]), int(parts[1])
    except ValueError:
        return None
    return user_id if expiry > time.time() else None


def _token_hash(raw: str) -> str:
    return hashlib.sha256(raw.encode()).hexdigest()


def create_api_token(db: Session, user: User, name: str) -> tuple[ApiToken, str]:
    """A new bearer token; the raw value is returned once and never stored."""
    raw = "rhb_" + secrets.token_urlsafe(32)
    token = ApiToken(user_id=user.id, name=name, prefix=raw[:12], token_hash=_token_hash(raw))
    db.add(token)
    db.flush()
    return token, raw


def user_for_api_token(db: Session, raw: str) -> User | None:
    token = db.scalar(select(ApiToken).where(ApiToken.token_hash == _token_hash(raw)))
    if token is None or token.revoked or not token.user.active:
        return None
    token.last_used_at = utcnow()
    return token.user


def require_role(user: User, *roles: Role) -> None:
    """Admins may do everything; everyone else needs one of ``roles``."""
    if user.role == Role.ADMIN.value or user.role in {r.value for r in roles}:
        return
    needed = " or ".join(r.value for r in roles) if roles else "admin"
    raise DomainError(403, f"this needs the role {needed}")
