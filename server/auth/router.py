"""Sign-in, sign-out, the current user, API tokens and (for admins) users."""

from __future__ import annotations

import secrets

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from sqlalchemy import select

from server.audit.service import record
from server.auth import service
from server.auth.models import ApiToken, User
from server.auth.schemas import (
    Login,
    LoginOut,
    TokenCreate,
    TokenCreated,
    TokenOut,
    UserCreate,
    UserOut,
    UserUpdate,
)
from server.deps import CSRF_COOKIE, DB, SESSION_COOKIE, Admin, AppSettings, CurrentUser, PathId
from server.errors import not_found

router = APIRouter(prefix="/api", tags=["auth"])


@router.post("/auth/login", response_model=LoginOut)
def login(
    body: Login, response: Response, db: DB, settings: AppSettings
) -> LoginOut | JSONResponse:
    """Check the password; set the http-only session cookie and the CSRF cookie."""
    user = service.authenticate(db, body.username, body.password)
    if user is None:
        # Returned, not raised: the unit of work commits, so the failed attempt is audited.
        record(db, None, "login_failed", entity="user", entity_id=body.username)
        return JSONResponse(status_code=401, content={"detail": "wrong username or password"})
    token = service.issue_session(
        settings.secret_key.get_secret_value(), user.id, settings.session_hours
    )
    csrf = secrets.token_urlsafe(24)
    max_age = int(settings.session_hours * 3600)
    response.set_cookie(
        SESSION_COOKIE,
        token,
        max_age=max_age,
        httponly=True,
        secure=settings.cookie_secure,
        samesite="strict",
        path="/",
    )
    response.set_cookie(
        CSRF_COOKIE,
        csrf,
        max_age=max_age,
        httponly=False,
        secure=settings.cookie_secure,
        samesite="strict",
        path="/",
    )
    record(db, user, "login", entity="user", entity_id=user.id)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=csrf)


@router.post("/auth/logout", status_code=204)
def logout(response: Response, user: CurrentUser, db: DB) -> Response:
    record(db, user, "logout", entity="user", entity_id=user.id)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    response.status_code = 204
    return response


@router.get("/auth/me", response_model=UserOut)
def me(user: CurrentUser) -> User:
    return user


@router.get("/auth/tokens", response_model=list[TokenOut])
def list_tokens(user: CurrentUser, db: DB) -> list[ApiToken]:
    return list(db.scalars(select(ApiToken).where(ApiToken.user_id == user.id)))


@router.post("/auth/tokens", response_model=TokenCreated, status_code=201)
def create_token(body: TokenCreate, user: CurrentUser, db: DB) -> TokenCreated:
    """A bearer token for scripts, acting as the current user."""
    token, raw = service.create_api_token(db, user, body.name)
    record(
        db, user, "token_created", entity="api_token", entity_id=token.id, new={"name": body.name}
    )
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
def create_user(body: UserCreate, admin: Admin, db: DB) -> User:
    user = service.create_user(db, body.username, body.password, body.role.value, body.full_name)
    record(
        db,
        admin,
        "user_created",
        entity="user",
        entity_id=user.id,
        new={"username": user.username, "role": user.role},
    )
    return user


@router.patch("/users/{user_id}", response_model=UserOut)
def update_user(user_id: PathId, body: UserUpdate, admin: Admin, db: DB) -> User:
    user = db.get(User, user_id)
    if user is None:
        raise not_found("user")
    old = {"role": user.role, "active": user.active, "full_name": user.full_name}
    for key, value in body.model_dump(exclude_none=True).items():
        setattr(user, key, value.value if hasattr(value, "value") else value)
    record(
        db,
        admin,
        "user_updated",
        entity="user",
        entity_id=user.id,
        old=old,
        new={"role": user.role, "active": user.active, "full_name": user.full_name},
    )
    return user
