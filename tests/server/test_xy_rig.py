"""An xy gantry rig (issue 21) as the server sees it, through a real Zenoh bridge on loopback
and a real database: ``GET /api/rigs`` gives its kinematics and rectangle (no links), and a
new session's path is checked against that rectangle less the rig's margin."""

from __future__ import annotations

from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from httpx import Response
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pydantic import SecretStr

from controller.protocol import Exercise
from server.app import create_app
from server.auth.service import create_user
from server.rigs.reach import path_issue
from server.rigs.router import PATH_MARGIN_M, Rectangle, geometry_of
from server.settings import Settings
from tests.server.conftest import PASSWORD, SECRET, migrate
from tests.waiting import wait_for
from tests.xyrig import WORKSPACE, FakeXYRig

BOX = Rectangle(x_lo_m=WORKSPACE[0], x_hi_m=WORKSPACE[1], y_lo_m=WORKSPACE[2], y_hi_m=WORKSPACE[3])


@pytest.fixture
def xy_rig() -> Iterator[FakeXYRig]:
    with FakeXYRig() as rig:
        yield rig


@pytest.fixture
def bridged(database_url: str, xy_rig: FakeXYRig) -> Iterator[FastAPI]:
    """The app with its Zenoh bridge connected to the xy rig, and tina (therapist)."""
    migrate(database_url)
    settings = Settings(
        database_url=database_url, secret_key=SecretStr(SECRET), zenoh_connect=[xy_rig.endpoint]
    )
    app = create_app(settings, bridge=True)
    with app.state.db.sessions() as db:
        create_user(db, "tina", PASSWORD, "therapist", full_name="Tina")
        db.commit()
    yield app
    app.state.db.engine.dispose()


@pytest.fixture
def tina(bridged: FastAPI) -> Iterator[TestClient]:
    with TestClient(bridged) as client:  # the lifespan starts the bridge
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        assert r.status_code == 200, r.text
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _xy(client: TestClient) -> dict[str, Any] | None:
    rigs = [r for r in client.get("/api/rigs").json() if r["id"] == "rig-xy" and r["online"]]
    return rigs[0] if rigs else None


def test_an_xy_rig_is_listed_with_its_rectangle_and_no_links(tina: TestClient) -> None:
    rig = wait_until_listed(tina)
    g = rig["geometry"]
    assert g["kinematics"] == "xy" and g["source"] == "rig"
    assert g["workspace_m"] == {"x_lo_m": -0.25, "x_hi_m": 0.25, "y_lo_m": 0.25, "y_hi_m": 0.65}
    assert g["l1_m"] is None and g["l2_m"] is None
    assert g["reach_min_m"] is None and g["reach_max_m"] is None
    assert g["margin_m"] == PATH_MARGIN_M


def wait_until_listed(client: TestClient) -> dict[str, Any]:
    rig: dict[str, Any] = wait_for(
        lambda: _xy(client), 30.0, 0.1, why=lambda: "rig-xy never listed online"
    )
    return rig


def _create(client: TestClient, pid: int, exercise: dict[str, Any]) -> Response:
    body = {"patient_id": pid, "rig_id": "rig-xy", "exercise": exercise, "start": False}
    response: Response = client.post("/api/sessions", json=body)
    return response


def test_a_new_sessions_path_is_checked_against_the_rigs_rectangle(tina: TestClient) -> None:
    wait_until_listed(tina)
    stage = tina.get("/api/stages").json()[0]
    patient = {"code": "XY-1", "name": "Xavier", "stage_id": stage["id"]}
    pid = tina.post("/api/patients", json=patient).json()["id"]
    a_t = tina.get(f"/api/patients/{pid}").json()["effective"]["radii"]["a_t"]
    # Right edge 5 mm past x = 0.25 m less the margin: inside the nominal arm's annulus
    # (0.78 m), outside the gantry's rectangle.
    r = 0.05
    edge = WORKSPACE[1] - PATH_MARGIN_M
    wide: dict[str, Any] = {"kind": "circle", "center": [edge + 0.005 - r, 0.45], "size": [r, r]}
    Exercise(**wide)  # the path alone is valid: only the rig's rectangle refuses it
    refused = _create(tina, pid, wide)
    assert refused.status_code == 422, refused.text
    detail = refused.json()["detail"]
    assert "0.0050 m outside the gantry's reach" in detail
    assert tina.get("/api/sessions").json() == []  # nothing was created
    # 5 mm inside it, closer to the edge than the patient's a_t: accepted (the rectangle's
    # edges are travel limits, not singularities; the rig checks the same, margin only).
    assert a_t > 0.01
    inside = {"kind": "circle", "center": [edge - 0.005 - r, 0.45], "size": [r, r]}
    assert _create(tina, pid, inside).status_code == 201


def test_geometry_of_an_xy_status() -> None:
    g = geometry_of(SimpleNamespace(kinematics="xy", workspace=WORKSPACE, arm=(0.4, 0.4)))
    assert g.kinematics == "xy" and g.workspace_m == BOX and g.l1_m is None
    assert g.source == "rig"
    # without its rectangle (or an empty one): no rectangle, said so; never the arm's annulus
    for bad in (None, (0.2, -0.2, 0.3, 0.6), (0.0, 1.0)):
        g = geometry_of(SimpleNamespace(kinematics="xy", workspace=bad, arm=(0.4, 0.4)))
        assert g.workspace_m is None and g.source == "nominal" and g.reach_max_m is None
    # a two-link status is read as before
    g = geometry_of(SimpleNamespace(kinematics="two-link", workspace=None, arm=(0.3, 0.35)))
    assert g.kinematics == "two-link" and g.workspace_m is None
    assert g.reach_max_m == pytest.approx(0.65)


@settings(max_examples=60, deadline=None)
@given(
    cx=st.floats(-0.3, 0.3),
    cy=st.floats(0.2, 0.7),
    r=st.floats(0.01, 0.2),
    a_t=st.floats(0.0, 0.1),
)
def test_on_an_xy_rig_a_circle_fits_exactly_when_its_bounding_square_does(
    cx: float, cy: float, r: float, a_t: float
) -> None:
    """The server's check of an xy rig's path: the rig's margin inside the rectangle,
    whatever the patient's a_t (the edges are travel limits, not singularities)."""
    geometry = geometry_of(SimpleNamespace(kinematics="xy", workspace=WORKSPACE))
    m = PATH_MARGIN_M
    room = min(
        cx - r - (BOX.x_lo_m + m), BOX.x_hi_m - m - (cx + r),
        cy - r - (BOX.y_lo_m + m), BOX.y_hi_m - m - (cy + r),
    )  # fmt: skip
    assume(abs(room) >= 1e-4)  # not on the edge, to the sampling's precision
    ex = Exercise.model_construct(
        kind="circle", center=(cx, cy), size=(r, r), angle=0.0, period=8.0
    )
    problem = path_issue(ex, geometry, a_t)
    assert (problem is None) == (room > 0), (room, problem)
    if problem is not None:
        assert problem.code == "path-outside-reach" and problem.values["shape"] == "rectangle"
        assert problem.values["outside_m"] == pytest.approx(-room, abs=1e-4)
        assert f"{-room:.4f} m outside the gantry's reach" in problem.detail
