"""Authentication and authorisation: cookies and CSRF, API tokens, argon2 passwords, inactive
users, user administration, the read-only audit trail, the secret-key guard, and the
``rehab user create`` / ``rehab server`` commands."""

from __future__ import annotations

import asyncio
import hashlib
import io
from datetime import datetime, timedelta
from http.cookies import SimpleCookie
from typing import Any

import httpx
import hypothesis.strategies as st
import pytest
from argon2 import PasswordHasher
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given
from pydantic import SecretStr
from sqlalchemy import select, text, update

from server.app import create_app
from server.audit.models import AuditEntry
from server.auth.models import ApiToken, LoginSession, User
from server.auth.passwords import common_passwords, problem_with
from server.auth.router import DEVICE_COOKIE
from server.auth.service import LoginGuard
from server.auth.throttle import Backoff
from server.cli import main as rehab
from server.db import Database, utcnow
from server.deps import CSRF_COOKIE, SESSION_COOKIE
from server.errors import SESSION_EXPIRED
from server.models import Base
from server.settings import DEMO_SECRET, Settings, SettingsError
from tests.server.conftest import PASSWORD, PRODUCTION_HASHER, SECRET, signed_in


def _login(client: TestClient, username: str, password: str = PASSWORD) -> Any:
    return client.post("/api/auth/login", json={"username": username, "password": password})


def _set_cookies(response: Any) -> dict[str, Any]:
    """The cookies a response sets, parsed with their attributes."""
    cookies: dict[str, Any] = {}
    for header in response.headers.get_list("set-cookie"):
        jar: SimpleCookie = SimpleCookie()
        jar.load(header)
        for name, morsel in jar.items():
            cookies[name] = morsel
    return cookies


def _audit(app: FastAPI, action: str) -> list[AuditEntry]:
    with app.state.db.sessions() as db:
        return list(db.scalars(select(AuditEntry).where(AuditEntry.action == action)))


def _user(app: FastAPI, username: str) -> User:
    database: Database = app.state.db
    with database.sessions() as db:
        user = db.scalar(select(User).where(User.username == username))
        assert user is not None
        return user


def _bearer(app: FastAPI, raw: str) -> TestClient:
    client = TestClient(app)
    client.headers["Authorization"] = f"Bearer {raw}"
    return client


def _new_token(client: TestClient, name: str = "script") -> dict[str, Any]:
    response = client.post("/api/auth/tokens", json={"name": name})
    assert response.status_code == 201, response.text
    created: dict[str, Any] = response.json()
    return created


# --- sign-in, cookies, CSRF -----------------------------------------------------------------


def test_login_sets_an_http_only_strict_session_cookie_and_a_csrf_cookie(
    app: FastAPI, anonymous: TestClient
) -> None:
    response = _login(anonymous, "tina")
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["user"]["username"] == "tina" and body["user"]["role"] == "therapist"
    cookies = _set_cookies(response)
    session, csrf = cookies[SESSION_COOKIE], cookies[CSRF_COOKIE]
    assert session["httponly"] is True
    assert session["samesite"].lower() == "strict"
    assert session["path"] == "/"
    assert int(session["max-age"]) > 0
    assert csrf["samesite"].lower() == "strict"
    assert not csrf["httponly"], "the dashboard's script must read the CSRF cookie"
    assert csrf.value == body["csrf_token"] and len(csrf.value) >= 24
    assert PASSWORD not in session.value
    assert anonymous.get("/api/auth/me").json()["username"] == "tina"
    assert [e.username for e in _audit(app, "login")] == ["tina"]


def test_secure_cookies_when_configured(app: FastAPI, settings: Settings) -> None:
    secure = create_app(settings.model_copy(update={"cookie_secure": True}), bridge=False)
    try:
        response = _login(TestClient(secure), "tina")
        cookies = _set_cookies(response)
        assert cookies[SESSION_COOKIE]["secure"] and cookies[CSRF_COOKIE]["secure"]
    finally:
        secure.state.db.engine.dispose()


@pytest.mark.parametrize("username", ["tina", "nobody"])
def test_a_wrong_password_is_401(app: FastAPI, username: str) -> None:
    client = TestClient(app)
    response = _login(client, username, "not the password at all")
    assert response.status_code == 401
    assert response.json()["detail"] == "wrong username or password"
    assert SESSION_COOKIE not in _set_cookies(response)
    assert client.get("/api/auth/me").status_code == 401


@pytest.mark.parametrize("username", ["tina", "nobody"])
def test_a_failed_login_is_audited(app: FastAPI, username: str) -> None:
    """A failed sign-in leaves an audit entry (written in its own transaction, so the 401
    does not roll it back). A name that is no user's is not stored: it is often a password
    typed into the wrong field."""
    assert _login(TestClient(app), username, "not the password at all").status_code == 401
    failed = _audit(app, "login_failed")
    known = username == "tina"
    expected_id = str(_user(app, "tina").id) if known else "unknown"
    assert [(e.entity, e.entity_id, e.user_id, e.username) for e in failed] == [
        ("user", expected_id, None, "")
    ]
    assert failed[0].new == {"address": "testclient", "known_user": known}
    assert "nobody" not in repr([(e.entity_id, e.new, e.reason) for e in failed])


def test_a_tampered_or_unknown_session_cookie_is_401(app: FastAPI) -> None:
    client = signed_in(app, "tina")
    token = client.cookies[SESSION_COOKIE]
    flipped = token[:-1] + ("A" if token[-1] != "A" else "B")
    client.cookies.set(SESSION_COOKIE, flipped)
    response = client.get("/api/auth/me")
    assert response.status_code == 401
    assert response.json()["type"] == SESSION_EXPIRED and response.json()["reason"] == "unknown"
    client.cookies.set(SESSION_COOKIE, "garbage")
    assert client.get("/api/auth/me").status_code == 401
    client.cookies.set(SESSION_COOKIE, token)
    assert client.get("/api/auth/me").status_code == 200


def test_the_cookie_holds_a_random_token_and_the_database_only_its_hash(app: FastAPI) -> None:
    client = signed_in(app, "tina")
    token = client.cookies[SESSION_COOKIE]
    assert len(token) >= 40
    with app.state.db.sessions() as db:
        rows = list(db.scalars(select(LoginSession)))
    assert [r.token_hash for r in rows] == [hashlib.sha256(token.encode()).hexdigest()]
    assert rows[0].ended_at is None and rows[0].expires_at > rows[0].created_at


def test_an_expired_sign_in_is_401_with_its_reason(app: FastAPI) -> None:
    client = signed_in(app, "tina")
    with app.state.db.sessions() as db:
        db.execute(update(LoginSession).values(expires_at=utcnow() - timedelta(seconds=1)))
        db.commit()
    response = client.get("/api/auth/me")
    assert response.status_code == 401
    assert response.headers["content-type"] == "application/problem+json"
    body = response.json()
    assert body["type"] == SESSION_EXPIRED and body["reason"] == "expired"
    assert "sign in again" in body["detail"]


@pytest.mark.parametrize("csrf", [None, "", "wrong-token"])
def test_a_change_with_the_cookie_but_without_the_csrf_token_is_403(
    app: FastAPI, csrf: str | None
) -> None:
    client = signed_in(app, "admin")
    good = client.headers.pop("X-CSRF-Token")
    if csrf is not None:
        client.headers["X-CSRF-Token"] = csrf
    for method, path, body in (
        ("POST", "/api/auth/tokens", {"name": "x"}),
        ("POST", "/api/users", {"username": "new", "password": PASSWORD, "role": "engineer"}),
        ("PATCH", f"/api/users/{_user(app, 'tina').id}", {"active": False}),
        ("POST", "/api/auth/logout", None),
    ):
        response = client.request(method, path, json=body)
        assert response.status_code == 403, (method, path, response.text)
        assert "CSRF" in response.json()["detail"]
    assert client.get("/api/auth/me").status_code == 200, "reads need no CSRF token"
    assert _user(app, "tina").active, "the refused change must not have happened"
    client.headers["X-CSRF-Token"] = good
    assert client.post("/api/auth/tokens", json={"name": "x"}).status_code == 201


def test_the_csrf_token_of_another_session_is_refused(app: FastAPI) -> None:
    tina, admin = signed_in(app, "tina"), signed_in(app, "admin")
    tina.headers["X-CSRF-Token"] = admin.headers["X-CSRF-Token"]
    assert tina.post("/api/auth/tokens", json={"name": "x"}).status_code == 403


def test_the_csrf_cookie_alone_proves_nothing(app: FastAPI) -> None:
    """The CSRF token is bound to the sign-in: a forged pair of cookie and header that agree
    with each other (the old double-submit check) is refused."""
    tina = signed_in(app, "tina")
    tina.cookies.set(CSRF_COOKIE, "forged-forged-forged-forged")
    tina.headers["X-CSRF-Token"] = "forged-forged-forged-forged"
    response = tina.post("/api/auth/tokens", json={"name": "x"})
    assert response.status_code == 403 and response.json()["type"] == "urn:rehab:problem:csrf"


def test_logout_ends_every_sign_in_of_the_user_on_the_server(app: FastAPI) -> None:
    """Signing out ends the session on the server: the old cookie (kept by an attacker, or
    in another browser) no longer works, and the page recognises why."""
    client, other_browser, admin = (
        signed_in(app, "tina"),
        signed_in(app, "tina"),
        signed_in(app, "admin"),
    )
    old_cookie = client.cookies[SESSION_COOKIE]
    response = client.post("/api/auth/logout")
    assert response.status_code == 204
    assert client.get("/api/auth/me").status_code == 401
    replayed = TestClient(app, cookies={SESSION_COOKIE: old_cookie})
    refused = replayed.get("/api/auth/me")
    assert refused.status_code == 401
    assert refused.json()["type"] == SESSION_EXPIRED and refused.json()["reason"] == "signed out"
    assert other_browser.get("/api/auth/me").status_code == 401, "every sign-in of tina ends"
    assert admin.get("/api/auth/me").status_code == 200, "nobody else's"
    [entry] = _audit(app, "logout")
    assert entry.username == "tina" and entry.new == {"sessions_ended": 2}
    assert signed_in(app, "tina").get("/api/auth/me").status_code == 200, "signing in again works"


def test_the_current_session_gives_the_csrf_token_back(app: FastAPI) -> None:
    client = signed_in(app, "tina")
    session = client.get("/api/auth/session")
    assert session.status_code == 200
    assert session.json()["csrf_token"] == client.headers["X-CSRF-Token"]
    assert session.json()["user"]["username"] == "tina"


def test_a_password_change_ends_every_sign_in_and_keeps_this_browser(app: FastAPI) -> None:
    client, other = signed_in(app, "tina"), signed_in(app, "tina")
    new_password = "seventeen quiet herons"
    weak = client.post(
        "/api/auth/password",
        json={"current_password": PASSWORD, "new_password": "tina tina tina tina"},
    )
    assert weak.status_code == 422 and weak.json()["errors"][0]["field"] == "password"
    wrong = client.post(
        "/api/auth/password",
        json={"current_password": "not it at all", "new_password": new_password},
    )
    assert wrong.status_code == 422
    changed = client.post(
        "/api/auth/password", json={"current_password": PASSWORD, "new_password": new_password}
    )
    assert changed.status_code == 200, changed.text
    assert other.get("/api/auth/me").json()["reason"] == "password changed"
    client.headers["X-CSRF-Token"] = changed.json()["csrf_token"]
    assert client.get("/api/auth/me").status_code == 200, "this browser has a new sign-in"
    assert client.post("/api/auth/tokens", json={"name": "x"}).status_code == 201
    assert _login(TestClient(app), "tina").status_code == 401
    assert _login(TestClient(app), "tina", new_password).status_code == 200


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"active": False}, "deactivated"),
        ({"role": "engineer"}, "role changed"),
        ({"password": "an entirely new phrase"}, "password reset"),
    ],
)
def test_an_admin_change_ends_the_users_sign_ins(
    app: FastAPI, change: dict[str, Any], reason: str
) -> None:
    tina, admin = signed_in(app, "tina"), signed_in(app, "admin")
    response = admin.patch(f"/api/users/{_user(app, 'tina').id}", json=change)
    assert response.status_code == 200, response.text
    refused = tina.get("/api/auth/me")
    assert refused.status_code == 401 and refused.json()["reason"] == reason
    assert admin.get("/api/auth/me").status_code == 200
    updated = _audit(app, "user_updated")
    assert (updated[-1].new or {}).get("sessions_ended") == 1
    assert admin.patch(f"/api/users/{_user(app, 'tina').id}", json={"full_name": "T"}).json()


def test_a_weak_password_reset_is_refused(app: FastAPI) -> None:
    admin = signed_in(app, "admin")
    response = admin.patch(f"/api/users/{_user(app, 'tina').id}", json={"password": "short"})
    assert response.status_code == 422
    assert _login(TestClient(app), "tina").status_code == 200


# --- API tokens -----------------------------------------------------------------------------


def test_a_bearer_token_works_without_csrf(app: FastAPI) -> None:
    created = _new_token(signed_in(app, "admin"))
    raw = created["token"]
    assert raw.startswith("rhb_") and created["prefix"] == raw[:12]
    script = _bearer(app, raw)
    assert script.get("/api/auth/me").json()["username"] == "admin"
    response = script.post(
        "/api/users", json={"username": "scripted", "password": PASSWORD, "role": "engineer"}
    )
    assert response.status_code == 201, response.text
    listed = script.get("/api/auth/tokens").json()
    assert [t["name"] for t in listed] == ["script"]
    assert "token" not in listed[0] and listed[0]["last_used_at"] is not None


def test_a_token_is_stored_hashed_never_in_plain_text(app: FastAPI) -> None:
    raw = _new_token(signed_in(app, "tina"))["token"]
    with app.state.db.sessions() as db:
        token = db.scalars(select(ApiToken)).one()
        assert token.token_hash == hashlib.sha256(raw.encode()).hexdigest()
        for table in Base.metadata.sorted_tables:
            for row in db.execute(select(table)):
                assert raw not in repr(tuple(row)), f"the raw token is stored in {table.name}"
                assert raw[4:] not in repr(tuple(row)), f"the raw token is stored in {table.name}"


def test_revoked_and_unknown_tokens_are_401(app: FastAPI) -> None:
    tina = signed_in(app, "tina")
    created = _new_token(tina)
    script = _bearer(app, created["token"])
    assert script.get("/api/auth/me").status_code == 200
    assert tina.delete(f"/api/auth/tokens/{created['id']}").status_code == 204
    assert script.get("/api/auth/me").status_code == 401
    assert script.post("/api/auth/tokens", json={"name": "again"}).status_code == 401
    assert _bearer(app, "rhb_" + "x" * 43).get("/api/auth/me").status_code == 401
    assert _bearer(app, "").get("/api/auth/me").status_code == 401
    assert [e.entity_id for e in _audit(app, "token_revoked")] == [str(created["id"])]


def test_nobody_revokes_another_users_token(app: FastAPI) -> None:
    created = _new_token(signed_in(app, "tina"))
    assert signed_in(app, "admin").delete(f"/api/auth/tokens/{created['id']}").status_code == 404
    assert _bearer(app, created["token"]).get("/api/auth/me").status_code == 200


# --- passwords and users --------------------------------------------------------------------


def test_passwords_are_stored_as_argon2id_hashes(app: FastAPI) -> None:
    with app.state.db.sessions() as db:
        hashes = list(db.scalars(select(User.password_hash)))
    assert len(hashes) == 3
    for stored in hashes:
        assert stored.startswith("$argon2id$"), stored
        assert PASSWORD not in stored
        assert PasswordHasher().verify(stored, PASSWORD)
    assert len(set(hashes)) == 3, "each hash has its own salt"


def test_the_production_hasher_is_argon2id_with_owasp_minimums() -> None:
    """OWASP: argon2id with at least 19 MiB and 2 passes (the suite itself uses a cheaper one)."""
    assert PRODUCTION_HASHER.type.name == "ID"
    assert PRODUCTION_HASHER.memory_cost >= 19 * 1024
    assert PRODUCTION_HASHER.time_cost >= 2
    assert PRODUCTION_HASHER.hash("x").startswith("$argon2id$")


def test_inactive_users_cannot_sign_in(app: FastAPI) -> None:
    admin, eddie = signed_in(app, "admin"), signed_in(app, "eddie")
    token = _new_token(eddie)["token"]
    eddie_id = _user(app, "eddie").id
    response = admin.patch(f"/api/users/{eddie_id}", json={"active": False})
    assert response.status_code == 200 and response.json()["active"] is False
    assert _login(TestClient(app), "eddie").status_code == 401
    assert eddie.get("/api/auth/me").status_code == 401, "an open session ends too"
    assert _bearer(app, token).get("/api/auth/me").status_code == 401, "and its tokens"
    assert admin.patch(f"/api/users/{eddie_id}", json={"active": True}).status_code == 200
    assert _login(TestClient(app), "eddie").status_code == 200


def test_admins_create_users_and_set_roles(admin: TestClient, app: FastAPI) -> None:
    response = admin.post(
        "/api/users",
        json={"username": "nora", "password": PASSWORD, "role": "therapist", "full_name": "Nora N"},
    )
    assert response.status_code == 201, response.text
    nora = response.json()
    assert nora["role"] == "therapist" and nora["active"] is True and "password" not in str(nora)
    assert signed_in(app, "nora").get("/api/auth/me").json()["role"] == "therapist"

    response = admin.patch(f"/api/users/{nora['id']}", json={"role": "engineer"})
    assert response.status_code == 200 and response.json()["role"] == "engineer"
    assert signed_in(app, "nora").get("/api/auth/me").json()["role"] == "engineer"
    assert {u["username"] for u in admin.get("/api/users").json()} == {
        "admin",
        "eddie",
        "nora",
        "tina",
    }

    created = _audit(app, "user_created")
    assert [(e.username, (e.new or {}).get("username")) for e in created] == [("admin", "nora")]
    updated = _audit(app, "user_updated")
    assert [((e.old or {})["role"], (e.new or {})["role"]) for e in updated] == [
        ("therapist", "engineer")
    ]


def test_user_creation_is_validated(admin: TestClient) -> None:
    taken = admin.post(
        "/api/users", json={"username": "tina", "password": PASSWORD, "role": "therapist"}
    )
    assert taken.status_code == 409
    short = admin.post("/api/users", json={"username": "x", "password": "short", "role": "admin"})
    assert short.status_code == 422
    role = admin.post("/api/users", json={"username": "x", "password": PASSWORD, "role": "root"})
    assert role.status_code == 422
    assert admin.patch("/api/users/999999", json={"role": "admin"}).status_code == 404


@pytest.mark.parametrize("who", ["therapist", "engineer"])
def test_only_admins_manage_users(request: pytest.FixtureRequest, app: FastAPI, who: str) -> None:
    client: TestClient = request.getfixturevalue(who)
    tina_id = _user(app, "tina").id
    assert client.get("/api/users").status_code == 403
    new = {"username": "sneaky", "password": PASSWORD, "role": "admin"}
    assert client.post("/api/users", json=new).status_code == 403
    assert client.patch(f"/api/users/{tina_id}", json={"role": "admin"}).status_code == 403
    assert client.patch(f"/api/users/{tina_id}", json={"active": False}).status_code == 403
    assert _user(app, "tina").role == "therapist" and _user(app, "tina").active


# --- the audit trail ------------------------------------------------------------------------


def test_the_audit_trail_cannot_be_edited(app: FastAPI, admin: TestClient) -> None:
    entries = admin.get("/api/audit").json()
    assert entries, "signing in is audited"
    entry_id = entries[0]["id"]
    for path in ("/api/audit", f"/api/audit/{entry_id}"):
        for method in ("PUT", "PATCH", "DELETE", "POST"):
            response = admin.request(method, path, json={"action": "nothing happened"})
            assert response.status_code in (404, 405), (method, path, response.status_code)
    operations = app.openapi()["paths"]
    audit_paths = {p: set(ops) for p, ops in operations.items() if p.startswith("/api/audit")}
    assert audit_paths == {"/api/audit": {"get"}}
    assert admin.get("/api/audit").json()[0]["id"] >= entry_id


def test_engineers_cannot_read_the_audit_trail(engineer: TestClient) -> None:
    assert engineer.get("/api/audit").status_code == 403


# --- the secret-key guard ---------------------------------------------------------------------


@pytest.mark.parametrize(
    "secret", ["", "changeme", "secret", "short-but-random-Zq81", DEMO_SECRET, "x" * 31]
)
def test_the_server_refuses_to_start_without_a_real_secret(secret: str) -> None:
    settings = Settings(secret_key=SecretStr(secret), demo=False, zenoh_enabled=False)
    with pytest.raises(SettingsError, match="REHAB_SECRET_KEY"):
        settings.checked()
    with pytest.raises(SettingsError):
        create_app(settings, bridge=False)


def test_a_real_secret_or_demo_mode_starts() -> None:
    assert Settings(secret_key=SecretStr(SECRET)).checked().secret_key.get_secret_value() == SECRET
    demo = Settings(secret_key=SecretStr(""), demo=True).checked()
    assert demo.secret_key.get_secret_value() == DEMO_SECRET


def test_rehab_server_without_a_secret_exits_2_without_a_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], database_url: str
) -> None:
    monkeypatch.setenv("REHAB_DATABASE_URL", database_url)
    monkeypatch.delenv("REHAB_SECRET_KEY", raising=False)
    monkeypatch.delenv("REHAB_DEMO", raising=False)
    assert rehab(["server", "--port", "8799"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rehab server: REHAB_SECRET_KEY must be a random secret")
    assert "Traceback" not in err
    monkeypatch.setenv("REHAB_SECRET_KEY", "short")
    assert rehab(["server"]) == 2


def test_rehab_server_refuses_an_unmigrated_database(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], database_url: str
) -> None:
    monkeypatch.setenv("REHAB_DATABASE_URL", database_url)
    monkeypatch.setenv("REHAB_SECRET_KEY", SECRET)
    monkeypatch.setenv("REHAB_ZENOH_ENABLED", "0")  # no bus, so no certificates needed
    monkeypatch.delenv("REHAB_DEMO", raising=False)
    assert rehab(["server"]) == 2
    assert "run `rehab db upgrade`" in capsys.readouterr().err


# --- rehab user create ------------------------------------------------------------------------


def test_rehab_user_create_from_stdin(
    app: FastAPI,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("a long enough password\n"))
    code = rehab(
        [
            "user",
            "create",
            "--username",
            "olga",
            "--role",
            "engineer",
            "--full-name",
            "Olga O",
            "--password-stdin",
            "--url",
            database_url,
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert "created user 'olga'" in capsys.readouterr().out
    olga = _user(app, "olga")
    assert (olga.role, olga.full_name, olga.active) == ("engineer", "Olga O", True)
    assert olga.password_hash.startswith("$argon2id$")
    client = TestClient(app)
    assert _login(client, "olga", "a long enough password").status_code == 200
    [entry] = _audit(app, "user_created")
    assert entry.new == {"username": "olga", "role": "engineer"} and "command line" in entry.reason


def test_rehab_user_create_prompts_twice(
    app: FastAPI,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    answers = iter(["another good password", "another good password"])
    monkeypatch.setattr("getpass.getpass", lambda prompt="": next(answers))
    argv = ["user", "create", "--username", "pia", "--role", "therapist", "--url", database_url]
    assert rehab(argv) == 0
    assert _login(TestClient(app), "pia", "another good password").status_code == 200

    answers = iter(["one good password!", "a different password"])
    assert rehab([*argv[:3], "pia2", *argv[4:]]) == 2
    assert "the passwords differ" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("username", "password", "message"),
    [
        ("tina", "a long enough password", "user 'tina' already exists"),
        ("newbie", "short", "the password must have at least 15 characters"),
        ("newbie", "password password 1", "the password is too common"),
        ("newbie", "newbie's own password", "must not contain the username"),
        ("bad name", "a long enough password", "username: String should match pattern"),
        ("newbie", "", "no password on stdin"),
    ],
)
def test_rehab_user_create_refusals_exit_2(
    app: FastAPI,
    database_url: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    username: str,
    password: str,
    message: str,
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO(password + "\n"))
    code = rehab(
        [
            "user",
            "create",
            "--username",
            username,
            "--role",
            "therapist",
            "--password-stdin",
            "--url",
            database_url,
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("rehab user: ") and message in err, err
    assert "Traceback" not in err and (not password or password not in err)
    with app.state.db.sessions() as db:
        assert db.execute(text("SELECT count(*) FROM users")).scalar_one() == 3


def test_rehab_user_create_needs_a_migrated_database(
    database_url: str, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("a long enough password\n"))
    code = rehab(
        [
            "user",
            "create",
            "--username",
            "x",
            "--role",
            "admin",
            "--password-stdin",
            "--url",
            database_url,
        ]
    )
    assert code == 2
    assert "run `rehab db upgrade`" in capsys.readouterr().err


def test_the_cli_offers_exactly_the_roles() -> None:
    from server.auth.models import Role
    from server.cli import ROLES

    assert set(ROLES) == {role.value for role in Role}


# --- the password rule (NIST SP 800-63B) ----------------------------------------------------


@pytest.mark.parametrize(
    ("password", "why"),
    [
        ("fourteen chars", "at least 15 characters"),
        ("aaaaaaaaaaaaaaaaaaaa", "repetitive or sequential"),
        ("abcabcabcabcabcabc", "repetitive or sequential"),
        ("123456789012345678", "repetitive or sequential"),
        ("qwertyuiopasdfgh", "repetitive or sequential"),
        ("passwordpassword", "too common"),
        ("P@ssw0rd 2024 !!!!", "too common"),
        ("Rehabilitation2024", "too common"),
        ("iloveyou 12345678", "too common"),
        ("nora-has-a-password", "username"),
        ("my name is Nora Nilsen", "username"),
        ("x" * 257, "at most 256"),
    ],
)
def test_weak_passwords_are_refused_with_the_reason(password: str, why: str) -> None:
    problem = problem_with(password, username="nora", full_name="Nora Nilsen")
    assert problem is not None and why in problem, problem


@pytest.mark.parametrize(
    "password",
    [
        PASSWORD,
        "rehab-demo-password",
        "seventeen quiet herons",
        "Grüße aus dem Süden 🌿",
        " " * 3 + "a spaced out phrase",
    ],
)
def test_good_passwords_pass(password: str) -> None:
    assert problem_with(password, username="nora", full_name="Nora Nilsen") is None


def test_the_common_password_list_ships_with_the_package() -> None:
    listed = common_passwords()
    assert len(listed) >= 150 and "password" in listed and "qwerty" in listed
    assert all(entry == entry.casefold() and " " not in entry for entry in listed)


@given(
    username=st.from_regex(r"[a-z]{3,12}", fullmatch=True),
    before=st.text(min_size=0, max_size=20),
    after=st.text(min_size=0, max_size=20),
)
def test_a_password_holding_the_username_is_always_refused(
    username: str, before: str, after: str
) -> None:
    password = (before + username + after).ljust(20, "~")
    assert problem_with(password, username=username) is not None


@given(st.text(max_size=14))
def test_a_short_password_is_always_refused(password: str) -> None:
    assert problem_with(password, username="u") == "the password must have at least 15 characters"


def test_the_api_applies_the_rule(admin: TestClient) -> None:
    response = admin.post(
        "/api/users",
        json={"username": "nora", "password": "nora says hello world", "role": "admin"},
    )
    assert response.status_code == 422
    body = response.json()
    assert body["errors"][0]["field"] == "password" and "username" in body["detail"]


# --- throttling of failed sign-ins ----------------------------------------------------------


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _throttled_app(app: FastAPI, **limits: Any) -> Clock:
    """Replace the app's sign-in throttle by one with ``limits`` and a hand-moved clock (its
    backoff in the app's database, as the app's own: ``server.auth.throttle_store``)."""
    settings: Settings = app.state.settings.model_copy(update=limits)
    guard = LoginGuard.of(settings, app.state.db)
    clock = Clock()
    guard.accounts.clock = guard.addresses.clock = guard.audit.clock = clock
    guard.audit._overall = (guard.audit.overall_burst, clock.now)
    app.state.login_guard = guard
    return clock


def test_backoff_doubles_from_the_free_failures_up_to_the_cap() -> None:
    backoff = Backoff(free=5, base_s=1.0, max_s=300.0, forget_s=900.0)
    delays = [backoff.delay(n) for n in range(1, 16)]
    print("\nblock after each failure in a row, s:", delays)
    assert delays[:5] == [0.0] * 5
    assert delays[5:11] == [1.0, 2.0, 4.0, 8.0, 16.0, 32.0]
    assert delays[-1] == 300.0 and max(delays) == 300.0


@given(
    free=st.integers(0, 50),
    base=st.floats(0.01, 60.0),
    cap=st.floats(0.01, 3600.0),
    failures=st.lists(st.floats(0.0, 2000.0), min_size=1, max_size=60),
)
def test_no_failure_pattern_locks_a_key_for_longer_than_the_cap(
    free: int, base: float, cap: float, failures: list[float]
) -> None:
    """Whatever the timing of the failures, a key is never blocked for more than ``max_s``
    after its latest failure, and is free again ``forget_s`` after it: no permanent lockout."""
    clock = Clock()
    backoff = Backoff(free=free, base_s=base, max_s=cap, forget_s=900.0, clock=clock)
    previous = 0.0
    for gap in failures:
        clock.now += gap
        block = backoff.failure("k")
        assert 0.0 <= block <= cap
        assert backoff.retry_after("k") <= cap + 1e-6
        previous = block
    assert backoff.retry_after("k") == pytest.approx(previous, abs=1e-6)
    clock.now += 900.0 + 1e-6
    assert backoff.retry_after("k") == 0.0


def test_failed_logins_back_off_per_account_with_429_and_retry_after(app: FastAPI) -> None:
    clock = _throttled_app(app, login_free_failures_account=3, login_backoff_base_s=2.0)
    stranger = TestClient(app)
    codes = [_login(stranger, "tina", "a wrong guess, again").status_code for _ in range(4)]
    assert codes == [401, 401, 401, 401], "the 4th failure is checked, then blocks for 2 s"
    blocked = _login(stranger, "tina")  # even the right password: not checked while blocked
    assert blocked.status_code == 429
    assert blocked.headers["retry-after"] == "2"
    body = blocked.json()
    assert body["type"] == "urn:rehab:problem:login-throttled" and "account" in body["detail"]
    assert blocked.headers["content-type"] == "application/problem+json"
    clock.now += 2.1
    assert _login(stranger, "tina", "a wrong guess, again").status_code == 401
    assert _login(stranger, "tina").headers["retry-after"] == "4", "doubled"
    assert _login(TestClient(app), "admin").status_code == 200, "other accounts are unaffected"
    clock.now += 4.1
    assert _login(stranger, "tina").status_code == 200, "the block ends: no permanent lockout"
    assert _login(stranger, "tina", "wrong once more").status_code == 401, "success resets"
    assert _login(stranger, "tina").status_code == 200


def test_a_browser_that_signed_in_before_is_not_locked_out_by_a_stranger(app: FastAPI) -> None:
    """The stranger's failures block the account for unknown browsers only: tina's own
    browser carries the device cookie of her last sign-in and has its own throttle."""
    _throttled_app(app, login_free_failures_account=2, login_backoff_max_s=3600.0)
    tina = TestClient(app)
    assert _login(tina, "tina").status_code == 200
    assert tina.cookies.get(DEVICE_COOKIE)
    assert tina.post("/api/auth/logout", headers={"X-CSRF-Token": tina.cookies[CSRF_COOKIE]})
    stranger = TestClient(app)
    for _ in range(12):
        _login(stranger, "tina", "brute force guess")
    assert _login(stranger, "tina").status_code == 429
    assert _login(tina, "tina").status_code == 200, "her own browser still signs in"
    forged = TestClient(app, cookies={DEVICE_COOKIE: "abc.def"})
    assert _login(forged, "tina").status_code == 429, "a forged device cookie does not help"


def test_failed_logins_back_off_per_address_across_accounts(app: FastAPI) -> None:
    _throttled_app(app, login_free_failures_address=4, login_free_failures_account=100)
    client = TestClient(app)
    names = [f"user{i}" for i in range(5)]
    assert [_login(client, n, "guessing guessing").status_code for n in names] == [401] * 5
    blocked = _login(client, "admin")
    assert blocked.status_code == 429 and "address" in blocked.json()["detail"]
    assert int(blocked.headers["retry-after"]) >= 1


def test_throttled_attempts_check_no_password_and_are_counted(
    app: FastAPI, monkeypatch: pytest.MonkeyPatch
) -> None:
    _throttled_app(app, login_free_failures_account=1)
    client = TestClient(app)
    before = _sample("rehab_login_throttled_total", {"scope": "account"})
    for _ in range(2):
        _login(client, "tina", "wrong wrong wrong")
    calls: list[str] = []

    def counted(*_: Any) -> bool:
        calls.append("verify")
        return True

    monkeypatch.setattr("server.auth.service.verify_password", counted)
    assert _login(client, "tina").status_code == 429
    assert calls == [], "no argon2 work for a blocked attempt"
    assert _sample("rehab_login_throttled_total", {"scope": "account"}) == before + 1


def test_failed_login_audit_rows_are_rate_limited(app: FastAPI) -> None:
    clock = _throttled_app(
        app,
        failed_login_audit_burst=3,
        failed_login_audit_per_minute=1.0,
        login_free_failures_account=1000,
        login_free_failures_address=1000,
    )
    client = TestClient(app)
    for i in range(10):
        _login(client, f"someone{i}", "not a password at all")
    rows = _audit(app, "login_failed")
    assert len(rows) == 3, "a burst of 3, then nothing until the bucket refills"
    clock.now += 61.0
    _login(client, "tina", "not a password at all")
    rows = _audit(app, "login_failed")
    assert len(rows) == 4 and (rows[-1].new or {})["suppressed_before"] == 7


def _sample(name: str, labels: dict[str, str] | None = None) -> float:
    from server.ops.metrics import REGISTRY

    return REGISTRY.get_sample_value(name, labels or {}) or 0.0


# --- API tokens: expiry, throttled last_used_at ---------------------------------------------


def test_a_token_can_expire(app: FastAPI) -> None:
    tina = signed_in(app, "tina")
    response = tina.post("/api/auth/tokens", json={"name": "week", "expires_in_days": 7})
    assert response.status_code == 201
    created = response.json()
    assert created["expires_at"] is not None
    script = _bearer(app, created["token"])
    assert script.get("/api/auth/me").status_code == 200
    with app.state.db.sessions() as db:
        db.execute(update(ApiToken).values(expires_at=utcnow() - timedelta(seconds=1)))
        db.commit()
    refused = script.get("/api/auth/me")
    assert refused.status_code == 401 and "expired" in refused.json()["detail"]
    for bad in (True, 0, 3651, "7", 1.5):
        answer = tina.post("/api/auth/tokens", json={"name": "x", "expires_in_days": bad})
        assert answer.status_code == 422, bad
    assert _new_token(tina, "forever")["expires_at"] is None


def test_what_the_tokens_page_shows(app: FastAPI) -> None:
    """The dashboard's API tokens page (web/src/pages/tokens.tsx) relies on: the expiry it
    sends (90 days unless changed) stored as that many days after creation, the secret only
    in the creation's answer, each listed token's prefix the start of its secret, and a
    revoked token still listed as revoked (its secret refused)."""
    eddie = signed_in(app, "eddie")
    made = eddie.post("/api/auth/tokens", json={"name": "nightly", "expires_in_days": 90})
    assert made.status_code == 201, made.text
    created = made.json()
    lifetime = datetime.fromisoformat(created["expires_at"]) - datetime.fromisoformat(
        created["created_at"]
    )
    assert abs(lifetime - timedelta(days=90)) < timedelta(seconds=5), lifetime
    [listed] = eddie.get("/api/auth/tokens").json()
    assert "token" not in listed and listed["prefix"] == created["token"][:12]
    assert listed["revoked"] is False and listed["expires_at"] == created["expires_at"]
    assert eddie.delete(f"/api/auth/tokens/{created['id']}").status_code == 204
    [revoked] = eddie.get("/api/auth/tokens").json()
    assert revoked["id"] == created["id"] and revoked["revoked"] is True
    assert _bearer(app, created["token"]).get("/api/auth/me").status_code == 401


def _last_used(app: FastAPI) -> Any:
    with app.state.db.sessions() as db:
        return db.scalars(select(ApiToken.last_used_at)).one()


def test_bearer_reads_do_not_write_on_every_request(app: FastAPI) -> None:
    """``last_used_at`` is written at most every ``token_touch_s`` (SQLite has one writer)."""
    raw = _new_token(signed_in(app, "tina"))["token"]
    script = _bearer(app, raw)
    assert script.get("/api/auth/me").status_code == 200
    first = _last_used(app)
    assert first is not None
    for _ in range(3):
        assert script.get("/api/auth/me").status_code == 200
    assert _last_used(app) == first, "no write within the touch interval"
    app.state.settings = app.state.settings.model_copy(update={"token_touch_s": 0.0})
    assert script.get("/api/auth/me").status_code == 200
    assert _last_used(app) > first


def test_a_flood_of_simultaneous_guesses_stops_at_the_free_allowance(app: FastAPI) -> None:
    """40 guesses sent at once: the password checks queue (one at a time) and each re-reads
    the throttle when its turn comes, so only the free failures and the one that starts the
    block are checked; every other guess is a 429 (issue 8: 40 clients × 3 wrong sign-ins)."""
    _throttled_app(app, login_free_failures_account=3, login_free_failures_address=1000)

    async def flood() -> list[int]:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://rig") as client:
            answers = await asyncio.gather(
                *(
                    client.post(
                        "/api/auth/login", json={"username": "tina", "password": f"guess {i}"}
                    )
                    for i in range(40)
                )
            )
        return [a.status_code for a in answers]

    codes = asyncio.run(flood())
    assert sorted(codes).count(401) == 4, codes
    assert codes.count(429) == 36


def test_the_audit_trail_pages_by_id_and_filters_by_user_and_time(
    admin: TestClient, therapist: TestClient
) -> None:
    """``before_id`` pages without overlap or gap, newest first; ``username``, ``since`` and
    ``until`` filter; a time without a zone or an empty window is a 422."""
    from datetime import UTC, datetime, timedelta

    everything = admin.get("/api/audit", params={"limit": 5000}).json()
    assert len(everything) >= 2
    pages: list[dict[str, object]] = []
    before: int | None = None
    while True:
        params: dict[str, object] = {"limit": 1}
        if before is not None:
            params["before_id"] = before
        page = admin.get("/api/audit", params=params).json()
        if not page:
            break
        pages += page
        before = int(page[-1]["id"])
    assert [e["id"] for e in pages] == [e["id"] for e in everything]
    tina = admin.get("/api/audit", params={"username": "tina"}).json()
    assert tina and all(e["username"] == "tina" for e in tina)
    newest = datetime.fromisoformat(everything[0]["at"])
    after = admin.get("/api/audit", params={"since": (newest + timedelta(seconds=1)).isoformat()})
    assert after.status_code == 200 and after.json() == []
    window = {
        "since": (newest - timedelta(hours=1)).isoformat(),
        "until": datetime.now(UTC).isoformat(),
    }
    assert everything[0]["id"] in [e["id"] for e in admin.get("/api/audit", params=window).json()]
    naive = admin.get("/api/audit", params={"since": "2026-12-15T08:00:00"})
    assert naive.status_code == 422 and "time zone" in naive.json()["detail"]
    empty = admin.get("/api/audit", params={"since": window["until"], "until": window["since"]})
    assert empty.status_code == 422


# --- the stop-only capability (a page's emergency stop outlives its sign-in) ----------------


def _rigs(app: FastAPI, *ids: str) -> None:
    from server.rigs.models import Rig

    with app.state.db.writer() as db:
        for rig_id in ids:
            db.add(Rig(id=rig_id, name=rig_id))
        db.commit()


def _capability(client: TestClient, *rigs: str) -> str:
    response = client.post("/api/auth/stop-capability", json={"rig_ids": list(rigs)})
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["rig_ids"] == sorted(rigs) and body["lifetime_s"] > 0
    token: str = body["token"]
    return token


def _estops(app: FastAPI) -> list[AuditEntry]:
    return _audit(app, "emergency_stop")


def test_a_stop_only_capability_keeps_the_emergency_stop_after_signing_out(
    app: FastAPI,
) -> None:
    """Issued while signed in, it still presses the rig's emergency stop after every sign-in
    of the user ended (here: no bridge, so the stop is tried and answered 409 "not
    running"; the browser test stops a real rig), audited as the original user's."""
    from server.auth.stopcap import HEADER

    _rigs(app, "rig-a", "rig-b")
    tina = signed_in(app, "tina")
    token = _capability(tina, "rig-a")
    assert tina.post("/api/auth/logout").status_code == 204
    page = TestClient(app)  # the page whose sign-in ended: no cookie works any more
    assert page.post("/api/rigs/rig-a/estop", json={}).status_code == 401  # canary: no sign-in
    assert _estops(app) == []
    response = page.post(
        "/api/rigs/rig-a/estop", json={"reason": "sign-in ended"}, headers={HEADER: token}
    )
    assert response.status_code == 409 and "bridge is not running" in response.text
    [row] = _estops(app)
    assert row.username == "tina" and row.entity_id == "rig-a"
    assert row.new is not None and row.new["via"] == "stop-only capability"
    assert row.new["sign_in"] > 0 and row.reason == "sign-in ended"


def test_the_stop_only_capability_does_nothing_else(app: FastAPI) -> None:
    """Another rig, a session on another rig, a reset, a stop, reading or changing anything,
    renewing itself: all refused, nothing audited as tina's; then the rig it covers is
    stopped with it (the path works)."""
    from server.auth.stopcap import HEADER
    from server.bootstrap import ensure_reference_data

    ensure_reference_data(app.state.db)  # the stages the lifespan would insert
    _rigs(app, "rig-a", "rig-b")
    tina = signed_in(app, "tina")
    token = _capability(tina, "rig-a")
    stage = tina.get("/api/stages").json()[0]["id"]
    patient = tina.post("/api/patients", json={"code": "C-1", "name": "Ada", "stage_id": stage})
    pid = patient.json()["id"]
    session = tina.post(
        "/api/sessions", json={"patient_id": pid, "rig_id": "rig-b", "start": False}
    )
    assert session.status_code == 201, session.text
    sid = session.json()["id"]
    tina.post("/api/auth/logout")
    page = TestClient(app, headers={HEADER: token})
    refused = {
        ("POST", "/api/rigs/rig-b/estop"): 403,
        ("POST", f"/api/sessions/{sid}/estop"): 403,  # its rig is rig-b
        ("POST", "/api/rigs/rig-a/reset"): 401,
        ("POST", f"/api/sessions/{sid}/stop"): 401,
        ("POST", f"/api/sessions/{sid}/cancel"): 401,
        ("POST", "/api/auth/stop-capability"): 401,
        ("GET", "/api/rigs"): 401,
        ("GET", "/api/patients"): 401,
        ("GET", "/api/auth/me"): 401,
        ("PATCH", f"/api/patients/{pid}"): 401,
    }
    for (method, url), status in refused.items():
        body: dict[str, Any] = {"rig_ids": ["rig-a"]} if "capability" in url else {}
        if method == "PATCH":
            body = {"name": "Eve", "reason": "x"}
        response = page.request(method, url, json=body)
        assert response.status_code == status, (method, url, response.text)
    assert _estops(app) == [] and _audit(app, "rig_reset") == []
    with app.state.db.sessions() as db:
        from server.patients.models import Patient

        found = db.get(Patient, pid)
        assert found is not None and found.name == "Ada"
    assert page.post("/api/rigs/rig-a/estop", json={}).status_code == 409  # allowed: tried
    assert [r.username for r in _estops(app)] == ["tina"]


def test_forged_expired_or_foreign_capabilities_are_refused(app: FastAPI) -> None:
    from server.auth import stopcap

    _rigs(app, "rig-a")
    tina = _user(app, "tina")
    good, _ = stopcap.issue(SECRET, user_id=tina.id, username="tina", sign_in=1, rigs=["rig-a"])
    body, mac = good.split(".")
    import base64
    import json

    def signed(claims: dict[str, Any], secret: str = SECRET) -> str:
        from server.auth.signed import sign

        return sign(secret, stopcap._DOMAIN, claims)

    claims = json.loads(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))
    other, _ = stopcap.issue("another-" + SECRET, user_id=tina.id, username="tina",
                             sign_in=1, rigs=["rig-a"])  # fmt: skip
    expired, _ = stopcap.issue(SECRET, user_id=tina.id, username="tina", sign_in=1,
                               rigs=["rig-a"], now=0.0)  # fmt: skip
    forged = {
        "tampered": f"{body[:-2]}{'A' if body[-2] != 'A' else 'B'}{body[-1]}.{mac}",
        "another server's": other,
        "expired": expired,
        "another kind": signed(claims | {"k": "reset"}),
        "another user": signed(claims | {"u": tina.id + 100}),
        "malformed": "not-a-capability",
        "bad claims": signed({"k": "estop"}),
    }
    client = TestClient(app)
    for what, token in forged.items():
        response = client.post("/api/rigs/rig-a/estop", json={}, headers={stopcap.HEADER: token})
        assert response.status_code == 401, (what, response.text)
        assert "stop-only capability refused" in response.json()["detail"], what
    assert _estops(app) == []
    response = client.post("/api/rigs/rig-a/estop", json={}, headers={stopcap.HEADER: good})
    assert response.status_code == 409, response.text  # the good one passes (canary)


def test_only_a_staff_browser_sign_in_gets_a_capability_for_known_rigs(app: FastAPI) -> None:
    _rigs(app, "rig-a")
    anonymous = TestClient(app)
    assert (
        anonymous.post("/api/auth/stop-capability", json={"rig_ids": ["rig-a"]}).status_code == 401
    )
    engineer = signed_in(app, "eddie")
    assert _capability(engineer, "rig-a")
    raw = _new_token(signed_in(app, "tina"))["token"]
    script = _bearer(app, raw)
    response = script.post("/api/auth/stop-capability", json={"rig_ids": ["rig-a"]})
    assert response.status_code == 403 and "browser sign-in" in response.text
    tina = signed_in(app, "tina")
    response = tina.post("/api/auth/stop-capability", json={"rig_ids": ["rig-a", "rig-x"]})
    assert response.status_code == 404 and "rig-x" in response.text
    for bad in ([], ["bad id!"], "rig-a"):
        response = tina.post("/api/auth/stop-capability", json={"rig_ids": bad})
        assert response.status_code == 422, response.text


@pytest.mark.parametrize("mark", ["\u202e", "\u2067", "\u200b", "\ufeff"])
def test_a_users_full_name_with_a_hidden_mark_is_refused(admin: TestClient, mark: str) -> None:
    body = {"username": "zed", "password": "a long enough passphrase", "role": "therapist"}
    r = admin.post("/api/users", json=body | {"full_name": f"Zed{mark} Admin"})
    assert r.status_code == 422 and f"U+{ord(mark):04X} at position 3" in r.text, r.text
    created = admin.post("/api/users", json=body | {"full_name": "Zed Zoë"})
    assert created.status_code == 201, created.text
    uid = created.json()["id"]
    r = admin.patch(f"/api/users/{uid}", json={"full_name": f"{mark}Zed"})
    assert r.status_code == 422 and f"U+{ord(mark):04X}" in r.text, r.text
    assert created.json()["full_name"] == "Zed Zoë"
