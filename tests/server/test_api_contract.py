"""The API's contract, derived from its own OpenAPI document so that a new route is covered
the day it is added:

(a) every operation is walked with plausible path parameters: anonymously every ``/api/...``
    operation except ``POST /api/auth/login`` answers 401, and as the engineer every operation
    under ``/api/patients`` answers 403 (engineers never see patient names);
(b) Schemathesis generates requests for every operation, signed in as the admin, and no
    response may be a server error.
"""

from __future__ import annotations

import asyncio
import json
import re
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from datetime import date, datetime
from typing import Any

import hypothesis.strategies as st
import pytest
import schemathesis
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import SecretStr
from schemathesis.checks import not_a_server_error
from schemathesis.python.asgi import ASGIClient
from schemathesis.specs.openapi.checks import positive_data_acceptance
from sqlalchemy import delete, select, update

from server.app import create_app
from server.auth.models import ApiToken, User
from server.auth.passwords import problem_with
from server.auth.service import create_api_token
from server.auth.throttle_store import LoginThrottle
from server.bootstrap import ensure_reference_data
from server.db import Database
from server.inputs import MAX_ID, bad_character
from server.patients.models import Patient
from server.settings import Settings
from server.stages.models import Stage
from tests.server.conftest import SECRET, backends, build_app, fresh_postgres, signed_in

METHODS = ("get", "put", "post", "patch", "delete", "head", "options")
#: Operations open without a sign-in: signing in, and a patient's screen claiming its
#: pairing code (one use, ten minutes, throttled; it yields a display-only capability).
PUBLIC_API = {("POST", "/api/auth/login"), ("POST", "/api/display/claim")}
#: Operations about the browser's own sign-in: a bearer token (the fuzzing client) gets 401.
BROWSER_ONLY = {("GET", "/api/auth/session")}
#: Read with a patient screen's display-only capability, never a sign-in (a sign-in gets 401;
#: tests/server/test_display.py covers what a capability gets).
DISPLAY_ONLY = {("GET", "/api/display/{rig_id}/stream")}
PATIENT_PREFIX = "/api/patients"

Operation = tuple[str, str]  # (METHOD, path template)


def _operations(app: FastAPI) -> list[tuple[str, str, dict[str, Any]]]:
    """Every (METHOD, path template, operation object) of the app's OpenAPI document."""
    found = []
    for path, item in app.openapi()["paths"].items():
        for method in METHODS:
            if method in item:
                found.append((method.upper(), path, item[method]))
    return found


def _plausible(parameter: dict[str, Any]) -> str:
    """A value of the parameter's type that a real client could send."""
    schema = parameter.get("schema", {})
    if "example" in schema:
        return str(schema["example"])
    if "enum" in schema:
        return str(schema["enum"][0])
    kind = schema.get("type") or next(
        (s.get("type") for s in schema.get("anyOf", []) if s.get("type") != "null"), "string"
    )
    if kind == "integer":
        return str(max(1, int(schema.get("minimum", 1))))
    if kind == "number":
        return str(max(0.0, float(schema.get("minimum", 0.0))))
    if kind == "boolean":
        return "true"
    return str(uuid.UUID(int=1))  # session ids are UUIDs; rig ids accept it too


def _url(path: str, operation: dict[str, Any]) -> str:
    for parameter in operation.get("parameters", []):
        if parameter.get("in") == "path":
            path = path.replace("{" + parameter["name"] + "}", _plausible(parameter))
    assert "{" not in path, f"unfilled path parameter in {path}"
    return path


def _walk(
    client: TestClient, operations: list[tuple[str, str, dict[str, Any]]]
) -> dict[Operation, int]:
    """The status of each operation, requested once with plausible path parameters."""
    return {
        (method, path): client.request(method, _url(path, op)).status_code
        for method, path, op in operations
    }


# --- (a) walking every route ----------------------------------------------------------------


def test_every_api_operation_needs_a_signed_in_user(
    app: FastAPI, anonymous: TestClient, record_property: Callable[[str, object], None]
) -> None:
    operations = [o for o in _operations(app) if o[1].startswith("/api/")]
    protected = [o for o in operations if (o[0], o[1]) not in PUBLIC_API]
    statuses = _walk(anonymous, protected)
    record_property("anonymous_walked", sorted(f"{m} {p}" for m, p in statuses))
    assert set(statuses) == {(m, p) for m, p, _ in protected}, "an operation was not walked"
    assert ("GET", "/api/auth/me") in statuses and ("GET", "/api/audit") in statuses
    wrong = {f"{m} {p}": code for (m, p), code in statuses.items() if code != 401}
    assert wrong == {}, f"answered anonymously without 401: {wrong}"
    assert {(m, p) for m, p, _ in operations} >= PUBLIC_API, "the login route moved"


def test_engineers_never_reach_patient_routes(
    app: FastAPI, engineer: TestClient, record_property: Callable[[str, object], None]
) -> None:
    patients = [o for o in _operations(app) if o[1].startswith(PATIENT_PREFIX)]
    assert patients, "no routes under /api/patients"
    statuses = _walk(engineer, patients)
    record_property("engineer_walked", sorted(f"{m} {p}" for m, p in statuses))
    assert set(statuses) == {(m, p) for m, p, _ in patients}
    wrong = {f"{m} {p}": code for (m, p), code in statuses.items() if code != 403}
    assert wrong == {}, f"engineer not refused with 403: {wrong}"


def test_the_engineer_is_signed_in_for_the_walk(engineer: TestClient) -> None:
    """The 403s above are role refusals, not a broken sign-in or CSRF header."""
    me = engineer.get("/api/auth/me")
    assert me.status_code == 200 and me.json()["role"] == "engineer"
    assert engineer.post("/api/auth/tokens", json={"name": "probe"}).status_code == 201


# --- integers past the database's range (found by Schemathesis) ------------------------------

#: Just past PostgreSQL's INTEGER (int4) and past SQLite's INTEGER (int64).
OUT_OF_RANGE = (2**31, 2**63)


def _resolve(document: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        schema = document["components"]["schemas"][name]
    return schema


def _unbounded_integer(schema: dict[str, Any]) -> bool:
    options = schema.get("anyOf", [schema])
    return any(o.get("type") == "integer" for o in options)


def _plausible_body(document: dict[str, Any], schema: dict[str, Any], n: int) -> dict[str, Any]:
    """The required properties of a JSON body, filled in (strings unique per request)."""
    body: dict[str, Any] = {}
    for name in schema.get("required", []):
        prop = _resolve(document, schema["properties"][name])
        kind = prop.get("type")
        if kind == "string" and "enum" not in prop:
            body[name] = f"Q{n}"
        else:
            text = _plausible({"schema": prop})
            body[name] = {"integer": int, "number": float}.get(kind, str)(text)  # type: ignore[arg-type]
    return body


def test_out_of_range_integers_are_not_server_errors(
    app: FastAPI, admin: TestClient, record_property: Callable[[str, object], None]
) -> None:
    """Every integer the API takes (path, query or body), set one past a database column's
    range (2**31 on PostgreSQL, 2**63 on SQLite), gets a 4xx, never a 500. Schemathesis found
    this once (``DataError: integer out of range``); ids are now bounded at the API. The test
    walks the OpenAPI document, so it covers new routes too."""
    document = app.openapi()
    stage = admin.get("/api/stages").json()[0]["id"]
    created = admin.post("/api/patients", json={"code": "P-1", "name": "A", "stage_id": stage})
    assert created.status_code == 201, created.text
    client = TestClient(app, raise_server_exceptions=False, cookies=dict(admin.cookies),
                        headers=dict(admin.headers))  # fmt: skip
    failures: dict[str, int] = {}
    probed: list[str] = []
    n = 0
    for method, path, op in _operations(app):
        if not path.startswith("/api/"):
            continue
        params = [p for p in op.get("parameters", []) if p.get("in") in ("path", "query")]
        body_schema = op.get("requestBody", {}).get("content", {}).get("application/json", {})
        body = _resolve(document, body_schema["schema"]) if body_schema else None
        targets = [(p["in"], p["name"]) for p in params if _unbounded_integer(p.get("schema", {}))]
        if body is not None:
            targets += [("body", name) for name, prop in body.get("properties", {}).items()
                        if _unbounded_integer(_resolve(document, prop))]  # fmt: skip
        for where, name in targets:
            for big in OUT_OF_RANGE:
                n += 1
                url, query = path, {}
                for p in params:
                    value = str(big) if (p["in"], p["name"]) == (where, name) else _plausible(p)
                    if p["in"] == "path":
                        url = url.replace("{" + p["name"] + "}", value)
                    elif (p["in"], p["name"]) == (where, name):
                        query[name] = value
                json = _plausible_body(document, body, n) if body is not None else None
                if json is not None and where == "body":
                    json[name] = big
                status = client.request(method, url, params=query, json=json).status_code
                probed.append(f"{method} {path} {where} {name}={big}: {status}")
                if status >= 500:
                    failures[f"{method} {path} ({where} {name}={big})"] = status
    record_property("out_of_range_probes", probed)
    assert probed, "no integer parameters found"
    if failures:
        pytest.fail("5xx for out-of-range integers:\n  " + "\n  ".join(failures))


# --- (b) Schemathesis: no server errors -----------------------------------------------------
#
# The schema is loaded at import time, as ``@schema.parametrize()`` needs it to make one test per
# operation, from an app that only serves its OpenAPI document (no database, no lifespan). The
# generated cases go to one migrated app per backend (``fuzzed_app``) through Schemathesis's
# in-process ASGI client, as the admin with a bearer token. (``schemathesis.pytest.from_fixture``
# would load the schema from a fixture instead, but Schemathesis 4.32 sets
# ``Function._nodeid``, which pytest 9 no longer has.)
#
# Bounded: the fuzzing phase only (the coverage phase's boundary cases triple the run time),
# MAX_EXAMPLES cases per operation, a fixed seed, no shrinking, no deadline.

MAX_EXAMPLES = 5
SEED = 20241214


@asynccontextmanager
async def _no_lifespan(_: FastAPI) -> AsyncIterator[None]:
    yield


def _document_app() -> FastAPI:
    settings = Settings(database_url="sqlite://", secret_key=SecretStr(SECRET), zenoh_enabled=False)
    app = create_app(settings, bridge=False)
    app.router.lifespan_context = _no_lifespan
    return app


DOCUMENT_APP = _document_app()
CONFIG = schemathesis.Config.from_dict(
    {
        "seed": SEED,
        "generation": {"max-examples": MAX_EXAMPLES, "database": "none", "no-shrink": True},
        "phases": {"coverage": {"enabled": False}},
    }
)
schema = schemathesis.openapi.from_asgi("/openapi.json", DOCUMENT_APP, config=CONFIG)
#: Hypothesis's side of the bound: the same count, no deadline, no example database.
FUZZ_SETTINGS = settings(
    max_examples=MAX_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None
)


def test_the_fuzzed_document_is_the_apps(app: FastAPI) -> None:
    assert DOCUMENT_APP.openapi() == app.openapi()


@pytest.fixture(scope="module", params=backends())
def fuzzed_app(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[FastAPI]:
    """One app per backend for all generated cases (a fresh one per operation doubles the run
    time); what the cases create accumulates, as it would on a real server."""
    if request.param == "sqlite":
        urls: Iterator[str] = iter([f"sqlite:///{tmp_path_factory.mktemp('fuzz') / 'rehab.db'}"])
    else:
        urls = fresh_postgres()
    for url in urls:
        app = build_app(
            Settings(database_url=url, secret_key=SecretStr(SECRET), zenoh_enabled=False)
        )
        ensure_reference_data(app.state.db)  # the stages the lifespan would insert
        try:
            yield app
        finally:
            app.state.db.engine.dispose()


@pytest.fixture(scope="module")
def admin_api(fuzzed_app: FastAPI) -> Iterator[ASGIClient]:
    """An in-process client with a bearer token of the admin (so no CSRF token is needed,
    whatever cookies a case carries). Not entered, so no lifespan: the data is ready."""
    database: Database = fuzzed_app.state.db
    with database.sessions() as db:
        admin = db.scalars(select(User).where(User.username == "admin")).one()
        _, raw = create_api_token(db, admin, "schemathesis")
        db.commit()
    client = ASGIClient(fuzzed_app)  # type: ignore[arg-type]  # MutableMapping vs dict scope
    client.headers["Authorization"] = f"Bearer {raw}"
    yield client
    client.close()


@pytest.fixture(scope="module")
def keep_admin(fuzzed_app: FastAPI) -> Callable[[], None]:
    """Undo what generated requests may do to the admin (deactivate, demote, revoke its
    token), so that every case is tested signed in."""
    database: Database = fuzzed_app.state.db

    def restore() -> None:
        with database.sessions() as db:
            admin_id = db.scalars(select(User.id).where(User.username == "admin")).one()
            db.execute(update(User).where(User.id == admin_id).values(active=True, role="admin"))
            db.execute(update(ApiToken).where(ApiToken.user_id == admin_id).values(revoked=False))
            db.commit()

    return restore


@schema.parametrize()
@FUZZ_SETTINGS
def test_no_server_errors(
    case: schemathesis.Case[Any], admin_api: ASGIClient, keep_admin: Callable[[], None]
) -> None:
    """No generated request, valid or not, makes the server fail. Known failures until fixed:
    operations taking integer ids (see ``test_out_of_range_integers_are_not_server_errors``)."""
    try:
        response = case.call(session=admin_api)
        case.validate_response(response, checks=[not_a_server_error])
        if (case.method, case.path) not in PUBLIC_API | BROWSER_ONLY | DISPLAY_ONLY:
            assert response.status_code != 401, "the case was not signed in: nothing was tested"
    finally:
        keep_admin()


# --- 405 and Allow: every route of a path, never the dashboard's fallback (ST204, ST205) ----

#: (method, path, the Allow the answer must carry; None: a 404, no such resource). Found by
#: Schemathesis with every check: the dashboard's GET fallback turned ``GET /api/auth/login``
#: into a 404, and Starlette's Allow named only the first route of a path.
WRONG_METHODS = [
    ("GET", "/api/auth/login", "POST"),
    ("OPTIONS", "/api/patients", "GET, POST"),
    ("PUT", "/api/patients/1", "GET, PATCH"),
    ("OPTIONS", "/api/display/rig-1/pair", "DELETE, GET, POST"),
    ("DELETE", "/healthz", "GET"),
    ("POST", "/api/unknown", None),
    ("DELETE", "/api/sessions/nothing/here", None),
]


@pytest.mark.parametrize(("method", "path", "allow"), WRONG_METHODS)
def test_a_wrong_method_is_a_405_naming_every_method_of_the_path(
    admin: TestClient, method: str, path: str, allow: str | None
) -> None:
    response = admin.request(method, path)
    if allow is None:
        assert _assert_problem(response, 404)["detail"] == f"no such resource: {path}"
        assert "allow" not in response.headers
    else:
        body = _assert_problem(response, 405)
        assert response.headers["allow"] == allow and allow in body["detail"]


def test_the_dashboard_still_answers_its_pages(anonymous: TestClient) -> None:
    """The fallback's 405 is only for paths the API has: any other GET is the page."""
    assert anonymous.get("/patients/3").status_code in (200, 503)  # 503: dashboard not built
    assert anonymous.post("/patients/3").status_code == 404


def test_non_json_answers_are_documented_with_their_media_types(app: FastAPI) -> None:
    """ST105 found the FHIR bundle, the live streams and the metrics undocumented."""
    paths = app.openapi()["paths"]
    expected = {
        "/api/patients/{patient_id}/fhir": "application/fhir+json",
        "/api/sessions/{session_id}/live": "text/event-stream",
        "/api/display/{rig_id}/stream": "text/event-stream",
        "/api/sessions/{session_id}/export.csv": "text/csv",
        "/api/sessions/{session_id}/export-50hz.csv": "text/csv",
        "/api/sessions/{session_id}/export.parquet": "application/vnd.apache.parquet",
        "/api/sessions/{session_id}/report.pdf": "application/pdf",
        "/metrics": CONTENT_TYPE_LATEST,
    }
    found = {p: list(paths[p]["get"]["responses"]["200"]["content"]) for p in expected}
    assert found == {p: [media] for p, media in expected.items()}


# --- one error shape: RFC 9457 problem details ----------------------------------------------

PROBLEM_KEYS = {"type", "title", "status", "detail", "instance"}


def _assert_problem(response: Any, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"] == "application/problem+json"
    body: dict[str, Any] = response.json()
    assert set(body) >= PROBLEM_KEYS, body
    assert body["status"] == status and isinstance(body["detail"], str) and body["detail"]
    return body


def test_every_kind_of_failure_is_a_problem(
    app: FastAPI, anonymous: TestClient, engineer: TestClient, admin: TestClient
) -> None:
    unknown = _assert_problem(anonymous.get("/api/nothing-here"), 404)
    assert unknown["type"] in {"about:blank", "urn:rehab:problem:not-found"}
    assert _assert_problem(anonymous.delete("/healthz"), 405)["title"] == "Method Not Allowed"
    assert _assert_problem(anonymous.get("/api/patients"), 401)["type"].endswith("not-signed-in")
    assert _assert_problem(engineer.get("/api/patients"), 403)["type"].endswith("forbidden")
    body = _assert_problem(admin.post("/api/patients", json={"code": "P 1"}), 422)
    assert {e["field"] for e in body["errors"]} >= {"code", "name", "stage_id"}
    assert body["detail"].startswith("invalid request: ")
    stage = admin.get("/api/stages").json()[0]["id"]
    new = {"code": "P-9", "name": "Ann", "stage_id": stage}
    assert admin.post("/api/patients", json=new).status_code == 201
    assert _assert_problem(admin.post("/api/patients", json=new), 409)["type"].endswith("conflict")
    bounds = _assert_problem(admin.get("/api/regions", params={"a_h": 5.0}), 422)
    assert bounds["errors"][0]["field"] == "a_h"


def test_an_unexpected_error_is_a_500_problem_that_names_nothing_internal(app: FastAPI) -> None:
    @app.post("/api/_boom")  # POST: the dashboard's fallback answers every unknown GET
    def boom() -> None:
        raise RuntimeError("password=hunter2 at /srv/secret/module.py line 7")

    client = TestClient(app, raise_server_exceptions=False)
    body = _assert_problem(client.post("/api/_boom"), 500)
    assert body["type"] == "urn:rehab:problem:internal-error"
    assert "hunter2" not in str(body) and "secret" not in str(body) and "Runtime" not in str(body)


# --- bad input is a 4xx, never a 500 (issue 8, item 5; SQLite and PostgreSQL) ---------------

CONTROL = ["\x00", "\x07", "\x1b", "\x7f", "\x85", "\ud800"]


@pytest.mark.parametrize("char", CONTROL, ids=lambda c: f"U+{ord(c):04X}")
def test_control_characters_in_any_text_field_are_422(admin: TestClient, char: str) -> None:
    stage = admin.get("/api/stages").json()[0]["id"]
    patient = {"code": "P-1", "name": "Ann", "stage_id": stage}
    assert admin.post("/api/patients", json=patient).status_code == 201
    pid = admin.get("/api/patients").json()[0]["id"]
    probes = [
        ("POST", "/api/patients", {**patient, "code": "P-2", "name": f"A{char}n"}),
        ("POST", "/api/patients", {**patient, "code": "P-3", "notes": f"line{char}"}),
        ("PATCH", f"/api/patients/{pid}", {"diagnosis": f"x{char}"}),
        ("PATCH", f"/api/patients/{pid}", {"a_h": 0.03, "reason": f"why{char}"}),
        ("PATCH", f"/api/patients/{pid}", {"overrides": {f"k{char}": 1.0}}),
        ("POST", "/api/auth/tokens", {"name": f"tok{char}"}),
        (
            "POST",
            "/api/users",
            {
                "username": "u1",
                "password": "a fine long phrase",
                "role": "admin",
                "full_name": f"U{char}",
            },
        ),
        ("POST", "/api/auth/login", {"username": f"tina{char}", "password": "x"}),
        (
            "POST",
            "/api/sessions",
            {"patient_id": pid, "rig_id": "rig-1", "exercise": {"kind": f"circle{char}"}},
        ),
    ]
    for method, path, body in probes:
        content = json.dumps(body)  # ASCII escapes: a lone surrogate can be sent too
        response = admin.request(
            method, path, content=content, headers={"content-type": "application/json"}
        )
        problem = _assert_problem(response, 422)
        assert "control character" in problem["detail"], (method, path, problem)
    assert [p["name"] for p in admin.get("/api/patients").json()] == ["Ann"]


@pytest.mark.parametrize(
    "url",
    [
        "/api/sessions/%00",
        "/api/patients/%00",
        "/api/rigs/rig%00/estop",
        "/api/audit?action=%00",
        "/api/patients?q=a%07b",
        "/api/sessions?%00=1",
    ],
)
def test_control_characters_in_the_url_are_422(admin: TestClient, url: str) -> None:
    method = "POST" if url.endswith("estop") else "GET"
    problem = _assert_problem(admin.request(method, url), 422)
    assert "control character" in problem["detail"]


@pytest.mark.parametrize(
    "url", ["/api/rigs/bad!id/estop", "/api/rigs/bad!id/reset", "/api/rigs/" + "r" * 65]
)
def test_malformed_rig_ids_are_422(admin: TestClient, url: str) -> None:
    method = "GET" if url.count("/") == 3 else "POST"
    problem = _assert_problem(admin.request(method, url), 422)
    assert problem["errors"][0]["field"] == "path.rig_id"


def test_malformed_session_ids_are_422(admin: TestClient) -> None:
    problem = _assert_problem(admin.get("/api/sessions/not-a-uuid"), 422)
    assert problem["errors"][0]["field"] == "path.session_id"
    assert admin.get(f"/api/sessions/{uuid.uuid4()}").status_code == 404


def test_tabs_and_line_breaks_are_fine_in_free_text(admin: TestClient) -> None:
    stage = admin.get("/api/stages").json()[0]["id"]
    notes = "first line\n\tindented second line\r\nthird"
    body = {"code": "P-1", "name": "Ann", "stage_id": stage, "notes": notes}
    created = admin.post("/api/patients", json=body)
    assert created.status_code == 201 and created.json()["notes"] == notes
    one_line = admin.patch(f"/api/patients/{created.json()['id']}", json={"name": "A\nB"})
    assert one_line.status_code == 422, "a name is one line"


def test_names_are_stripped_and_must_not_be_blank(admin: TestClient) -> None:
    stage = admin.get("/api/stages").json()[0]["id"]
    blank = admin.post("/api/patients", json={"code": "P-1", "name": "   ", "stage_id": stage})
    assert _assert_problem(blank, 422)["errors"][0]["field"] == "name"
    padded = admin.post(
        "/api/patients", json={"code": " P-1 ", "name": "  Ann  ", "stage_id": stage}
    )
    assert padded.status_code == 201 and (padded.json()["name"], padded.json()["code"]) == (
        "Ann",
        "P-1",
    )
    patch = admin.patch(f"/api/patients/{padded.json()['id']}", json={"name": "\t "})
    assert patch.status_code == 422
    assert admin.post("/api/auth/tokens", json={"name": "  "}).status_code == 422


@pytest.mark.parametrize("value", [True, "1", 1.0, 1.5, None])
def test_ids_and_numbers_are_strict(admin: TestClient, value: Any) -> None:
    """``stage_id: true`` used to be taken as 1."""
    stage = admin.get("/api/stages").json()[0]["id"]
    response = admin.post("/api/patients", json={"code": "P-1", "name": "A", "stage_id": value})
    assert _assert_problem(response, 422)["errors"][0]["field"] == "stage_id"
    created = admin.post("/api/patients", json={"code": "P-1", "name": "A", "stage_id": stage})
    pid = created.json()["id"]
    if value is not None:
        assert (
            admin.patch(f"/api/patients/{pid}", json={"a_h": value, "reason": "r"}).status_code
            == 422
        )
    assert admin.patch(f"/api/users/{pid}", json={"active": 1}).status_code == 422


@pytest.mark.parametrize("value", [0, 1.5, True, "0", "20000101"])
def test_dates_are_iso_text_not_numbers(admin: TestClient, value: Any) -> None:
    """``date_of_birth: 0`` was stored as 1970-01-01 and ``since=0.5`` read as half a second
    after 1970 (Schemathesis, negative_data_rejection: ST201)."""
    stage = admin.get("/api/stages").json()[0]["id"]
    body = {"code": "P-1", "name": "A", "stage_id": stage, "date_of_birth": value}
    problem = _assert_problem(admin.post("/api/patients", json=body), 422)
    assert problem["errors"][0]["field"] == "date_of_birth"
    assert admin.get("/api/patients").json() == []
    since = _assert_problem(admin.get("/api/audit", params={"since": str(value)}), 422)
    assert since["errors"][0]["field"] == "query.since"
    fine = {**body, "date_of_birth": "1950-02-03"}
    assert admin.post("/api/patients", json=fine).json()["date_of_birth"] == "1950-02-03"
    assert admin.get("/api/audit", params={"since": "2026-01-01T00:00:00Z"}).status_code == 200


def test_a_body_over_the_limit_is_refused_before_it_is_read(app: FastAPI) -> None:
    """A 60 MB anonymous login body used to be read whole: now the Content-Length alone is
    enough to refuse it, and a chunked body is read only up to the limit."""
    limit = app.state.settings.max_body_bytes
    client = TestClient(app)
    declared = client.post(
        "/api/auth/login",
        content=b"{" + b" " * (limit + 10) + b"}",
        headers={"content-type": "application/json"},
    )
    body = _assert_problem(declared, 413)
    assert body["limit_bytes"] == limit and body["type"].endswith("body-too-large")
    status, read = asyncio.run(_stream_chunked(app, 60 * 16, 65536))
    assert status == 413
    assert read <= limit + 65536, f"read {read} bytes of a refused 60 MB body"
    fine = client.post("/api/auth/login", json={"username": "tina", "password": "x" * 100})
    assert fine.status_code == 401, "bodies under the limit are parsed as before"


async def _stream_chunked(app: FastAPI, chunks: int, size: int) -> tuple[int, int]:
    """Send a chunked body (no Content-Length) straight to the ASGI app; the response status
    and how many bytes the app pulled before answering."""
    pulled = 0
    statuses: list[int] = []

    async def receive() -> dict[str, Any]:
        nonlocal pulled
        if pulled >= chunks * size:
            return {"type": "http.disconnect"}
        pulled += size
        return {"type": "http.request", "body": b" " * size, "more_body": pulled < chunks * size}

    async def send(message: dict[str, Any]) -> None:
        if message["type"] == "http.response.start":
            statuses.append(message["status"])

    scope = {
        "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
        "scheme": "http", "path": "/api/auth/login", "raw_path": b"/api/auth/login",
        "query_string": b"", "root_path": "", "client": ("127.0.0.1", 5000),
        "server": ("127.0.0.1", 80),
        "headers": [(b"content-type", b"application/json"), (b"transfer-encoding", b"chunked")],
    }  # fmt: skip
    await app(scope, receive, send)  # type: ignore[arg-type]
    return statuses[0], pulled


def test_the_body_limit_is_a_setting(settings: Settings) -> None:
    small = build_app(settings.model_copy(update={"max_body_bytes": 2048}))
    try:
        client = TestClient(small)
        payload = {"username": "tina", "password": "p" * 3000}
        assert client.post("/api/auth/login", json=payload).status_code == 413
        assert (
            client.post("/api/auth/login", json={"username": "t", "password": "p"}).status_code
            == 401
        )
    finally:
        small.state.db.engine.dispose()


def test_deeply_nested_json_is_a_4xx(admin: TestClient) -> None:
    deep = b"[" * 100_000 + b"]" * 100_000
    response = admin.post(
        "/api/auth/tokens", content=deep, headers={"content-type": "application/json"}
    )
    assert 400 <= response.status_code < 500


# --- operations: offline API docs, Prometheus metrics ----------------------------------------


def test_swagger_ui_is_served_from_local_files(anonymous: TestClient) -> None:
    page = anonymous.get("/docs")
    assert page.status_code == 200 and "swagger-ui" in page.text
    assets = re.findall(r"""(?:src|href)=['"]([^'"]+)['"]""", page.text)
    assert assets and all(a.startswith("/docs/assets/") for a in assets), assets
    assert "cdn" not in page.text.lower() and "https://" not in page.text
    for asset in assets:
        response = anonymous.get(asset)
        assert response.status_code == 200 and len(response.content) > 100, asset
    assert "/openapi.json" in page.text
    assert anonymous.get("/openapi.json").status_code == 200


def test_metrics_come_from_prometheus_client(anonymous: TestClient, app: FastAPI) -> None:
    from prometheus_client import CONTENT_TYPE_LATEST
    from prometheus_client.parser import text_string_to_metric_families

    from server.ops import metrics as ops

    ops.protocol_violation("rig-7", "malformed")
    ops.protocol_violation("no such rig!", "malformed")
    ops.loop_fault("rig-7", "TrajectoryError")
    ops.BRIDGE_QUEUE_BACKLOG.set(42)
    anonymous.post("/api/auth/login", json={"username": "nobody", "password": "x"})
    response = anonymous.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"] == CONTENT_TYPE_LATEST
    families = {f.name: f for f in text_string_to_metric_families(response.text)}
    for name in (
        "rehab_db_latency_seconds",
        "rehab_bridge_queue_backlog_samples",
        "rehab_storage_write_failures",
        "rehab_storage_write_retries",
        "rehab_protocol_violations",
        "rehab_loop_faults",
        "rehab_login_failures",
        "rehab_login_throttled",
        "rehab_http_request_seconds",
    ):
        assert name in families, name
    violations = {s.labels["rig"] for s in families["rehab_protocol_violations"].samples}
    assert {"rig-7", "invalid"} <= violations, "a made-up rig id does not become a label"
    assert families["rehab_bridge_queue_backlog_samples"].samples[0].value == 42
    assert families["rehab_login_failures"].samples[0].value >= 1


@pytest.mark.parametrize(
    "change",
    [{"patient_id": True}, {"patient_id": "1"}, {"start": 1}, {"rig_id": "  "}, {"rig_id": "a b"}],
)
def test_session_bodies_are_strict(admin: TestClient, change: dict[str, Any]) -> None:
    body = {"patient_id": 1, "rig_id": "rig-1", **change}
    problem = _assert_problem(admin.post("/api/sessions", json=body), 422)
    (name,) = change
    assert problem["errors"][0]["field"] == name


def test_a_stop_reason_is_one_clean_line(admin: TestClient) -> None:
    response = admin.post(f"/api/sessions/{uuid.uuid4()}/stop", json={"reason": "a\nb"})
    assert _assert_problem(response, 422)["errors"][0]["field"] == "reason"


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(username=st.text(max_size=80), password=st.text(min_size=1, max_size=40))
def test_any_text_in_an_anonymous_login_is_a_clean_4xx(
    app: FastAPI, username: str, password: str
) -> None:
    """Whatever text a stranger sends as a username or password (NUL, surrogates, C1
    controls, emoji, white space), the answer is 401, 422 or 429 with a problem body, never a
    5xx, on SQLite and PostgreSQL; and a 422 exactly when the text is not acceptable."""
    app.state.login_guard = None  # a fresh throttle per example (its backoff is stored)
    with app.state.db.writer() as db:
        db.execute(delete(LoginThrottle))
        db.commit()
    client = TestClient(app, raise_server_exceptions=False)
    body = json.dumps({"username": username, "password": password})
    response = client.post(
        "/api/auth/login", content=body, headers={"content-type": "application/json"}
    )
    assert response.status_code in (401, 422, 429), response.text
    assert response.headers["content-type"] == "application/problem+json"
    stripped = username.strip()
    acceptable = (
        0 < len(stripped) <= 64
        and bad_character(username, multiline=False) is None
        and bad_character(password) is None
    )
    assert (response.status_code == 422) == (not acceptable), (username, password)


def test_a_locked_database_is_a_503_problem_not_a_500(
    tmp_path: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Another process holds SQLite's write lock past the busy timeout: a change is answered
    503 with ``Retry-After`` (the page retries), and works again once the lock is gone."""
    import sqlite3

    import server.db

    monkeypatch.setattr(server.db, "SQLITE_BUSY_TIMEOUT_S", 0.5)
    path = tmp_path / "locked.db"
    application = build_app(
        Settings(database_url=f"sqlite:///{path}", secret_key=SecretStr(SECRET),
                 zenoh_enabled=False)
    )  # fmt: skip
    try:
        admin = signed_in(application, "admin")
        other = sqlite3.connect(path, timeout=0.1)
        other.execute("BEGIN EXCLUSIVE")
        try:
            client = TestClient(application, raise_server_exceptions=False)
            client.cookies, client.headers = admin.cookies, admin.headers
            response = client.post("/api/auth/tokens", json={"name": "while locked"})
            body = _assert_problem(response, 503)
            assert response.headers["retry-after"] == "1" and "busy" in body["detail"]
        finally:
            other.rollback()
            other.close()
        assert admin.post("/api/auth/tokens", json={"name": "after"}).status_code == 201
    finally:
        application.state.db.engine.dispose()


# --- (c) Schemathesis with every check ---------------------------------------------------------
#
# The same generated requests and more (the coverage phase too: boundary values, every
# undeclared method, missing required parameters), judged by every check Schemathesis 4.32
# has, not only "no 5xx": the response's status, media type, headers and body conform to the
# document (ST1xx), invalid requests are refused and valid ones accepted (ST201, ST202),
# undeclared methods are 405 with an Allow that matches (ST204, ST205). An audit found 28
# failures in 1 942 cases this way; each is fixed in the server and this run keeps them so.
#
# Not enabled: ``max_response_time`` (a wall-clock limit: not a contract, and flaky on a
# loaded machine). No-ops here, by how the API is built: ``ignored_auth`` (the document
# declares no security scheme; section (a) walks every route anonymously and as an engineer),
# and the stateful ``use_after_free``, ``ensure_resource_availability`` and
# ``object_level_authorization`` (they need a recorded scenario, which only the CLI's
# stateful phase keeps).
#
# Rules JSON Schema cannot state (the document says them in words): a date of birth not after
# today, ``since`` before ``until``, the password policy beyond its length (not common, not
# repetitive or sequential, not the user's name), the current password, ids that must name an
# existing stage or active patient, and ids written ``1.0`` (a JSON Schema integer; refused
# as the API is strict: ``test_ids_and_numbers_are_strict``). A case that breaks one of them
# must be refused with a 4xx problem instead of accepted: ``positive_data_acceptance`` alone
# is not applied to it (:func:`_unstatable`).

STRICT_CONFIG = schemathesis.Config.from_dict(
    {
        "seed": SEED,
        "generation": {"max-examples": MAX_EXAMPLES, "database": "none", "no-shrink": True},
        "phases": {"coverage": {"enabled": True}},
        "checks": {"enabled": True},
    }
)
strict_schema = schemathesis.openapi.from_asgi("/openapi.json", DOCUMENT_APP, config=STRICT_CONFIG)


def _integer_fields(document: dict[str, Any]) -> frozenset[str]:
    """The names of every body property the document types as an integer."""
    names = set()
    for component in document["components"]["schemas"].values():
        for name, prop in component.get("properties", {}).items():
            if _unbounded_integer(prop):
                names.add(name)
    return frozenset(names)


INTEGER_FIELDS = _integer_fields(DOCUMENT_APP.openapi())
NEW_PASSWORD_OPERATIONS = {("POST", "/api/users"), ("PATCH", "/api/users/{user_id}")}


def _integral_floats(value: Any, key: str = "") -> bool:
    if isinstance(value, dict):
        return any(_integral_floats(v, k) for k, v in value.items())
    if isinstance(value, list):
        return any(_integral_floats(v, key) for v in value)
    return isinstance(value, float) and value.is_integer() and key in INTEGER_FIELDS


def _an_id(value: Any) -> bool:
    """Whether ``value`` is an id the document allows (others are the schema's to refuse,
    and PostgreSQL cannot even look them up)."""
    return isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= MAX_ID


def _unstatable(case: schemathesis.Case[Any], database: Database) -> str | None:
    """Which rule beyond the document ``case`` breaks (see above), or ``None``."""
    body = case.body if isinstance(case.body, dict) else {}
    operation = (case.method.upper(), case.path)
    if _integral_floats(body):
        return "an integer written with a fraction part"
    born = body.get("date_of_birth")
    if isinstance(born, str) and born > date.today().isoformat():
        return "a date of birth in the future"
    query = case.query or {}
    since, until = query.get("since"), query.get("until")
    if isinstance(since, str) and isinstance(until, str):
        try:
            if datetime.fromisoformat(since) >= datetime.fromisoformat(until):
                return "since not before until"
        except ValueError:  # not ISO 8601 for Python: the server's own parser decides
            pass
    if operation == ("POST", "/api/auth/password"):
        return "the current password is the admin's, which no generator knows"
    with database.sessions() as db:
        password = body.get("password")
        if operation in NEW_PASSWORD_OPERATIONS and isinstance(password, str):
            username, full_name = body.get("username", ""), body.get("full_name", "")
            if operation[0] == "PATCH":
                user_id = (case.path_parameters or {}).get("user_id")
                user = db.get(User, user_id) if _an_id(user_id) else None
                username = user.username if user else ""
                full_name = full_name if isinstance(full_name, str) else ""
            if problem_with(password, username=str(username), full_name=str(full_name)):
                return "a password the policy refuses"
        stage = body.get("stage_id")
        if _an_id(stage) and db.get(Stage, stage) is None:
            return "a stage that does not exist"
        patient = body.get("patient_id")
        if _an_id(patient):
            row = db.get(Patient, patient)
            if row is None or row.archived:
                return "a patient that does not exist or is archived"
    return None


@strict_schema.parametrize()
@FUZZ_SETTINGS
def test_every_check_passes(
    case: schemathesis.Case[Any],
    fuzzed_app: FastAPI,
    admin_api: ASGIClient,
    keep_admin: Callable[[], None],
) -> None:
    """Every generated request, judged by every check (see above): 0 failures."""
    try:
        rule = _unstatable(case, fuzzed_app.state.db)
        response = case.call(session=admin_api)
        if rule is None:
            case.validate_response(response, transport_kwargs={"session": admin_api})
        else:
            case.validate_response(
                response,
                excluded_checks=[positive_data_acceptance],
                transport_kwargs={"session": admin_api},
            )
            assert 400 <= response.status_code < 500, (rule, response.status_code)
            media = response.headers["content-type"]  # a list: one per header line
            assert media == ["application/problem+json"], (rule, media)
    finally:
        keep_admin()
