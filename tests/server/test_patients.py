"""Patient profiles over HTTP on a real database: validation, the effective parameters
(stage → patient a_h → overrides, radii from ``controller.law``), roles, the audit trail and
the configuration request a live session gets."""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from controller.law import LawParams, radii
from server.patients.models import Patient
from server.patients.service import effective_params
from server.ports import ConfigPort
from server.rigs.models import Rig
from server.sessions.models import TherapySession

RADII = ("a_h", "a_i", "a_r", "a_t")


def _stages(client: TestClient) -> dict[str, dict[str, Any]]:
    return {s["code"]: s for s in client.get("/api/stages").json()}


def _create(client: TestClient, **fields: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "code": "P-001",
        "name": "Ada Lovelace",
        "stage_id": _stages(client)["S2"]["id"],
    }
    body.update(fields)
    response = client.post("/api/patients", json=body)
    assert response.status_code == 201, response.text
    created: dict[str, Any] = response.json()
    return created


def _audit(client: TestClient, patient_id: int, action: str | None = None) -> list[dict[str, Any]]:
    query: dict[str, Any] = {"entity": "patient", "entity_id": patient_id}
    if action:
        query["action"] = action
    response = client.get("/api/audit", params=query)
    assert response.status_code == 200, response.text
    entries: list[dict[str, Any]] = response.json()
    return entries


def _expected_radii(params: dict[str, Any]) -> dict[str, float]:
    return radii(LawParams(**params)).as_dict()


def _assert_same_params(actual: dict[str, Any], expected: dict[str, Any]) -> None:
    """Same keys; numbers equal to rounding, the rest (``a_r_reading``) exactly."""
    assert set(actual) == set(expected)
    for name, value in expected.items():
        if isinstance(value, str):
            assert actual[name] == value, name
        else:
            assert actual[name] == pytest.approx(value), name


# --- create, read, list, search --------------------------------------------------------------


def test_create_and_read(therapist: TestClient) -> None:
    stage = _stages(therapist)["S3"]
    created = _create(
        therapist,
        code="ab_12-X",
        name="Grace Hopper",
        stage_id=stage["id"],
        date_of_birth="1951-03-04",
        affected_side="right",
        diagnosis="ischaemic stroke",
        notes="prefers mornings",
    )
    assert created["code"] == "ab_12-X"
    assert created["date_of_birth"] == "1951-03-04"
    assert created["affected_side"] == "right"
    assert created["stage_id"] == stage["id"]
    assert created["stage_code"] == "S3"
    assert created["a_h"] is None
    assert created["overrides"] == {}
    assert created["archived"] is False
    read = therapist.get(f"/api/patients/{created['id']}")
    assert read.status_code == 200
    assert read.json() == created
    assert therapist.get("/api/patients/987654").status_code == 404


def test_defaults_of_optional_fields(therapist: TestClient) -> None:
    created = _create(therapist)
    assert created["date_of_birth"] is None
    assert created["affected_side"] == "left"
    assert created["diagnosis"] == ""
    assert created["notes"] == ""


def test_list_and_search_by_code_or_name(therapist: TestClient) -> None:
    _create(therapist, code="LEFT-01", name="Marie Curie")
    _create(therapist, code="RIGHT-02", name="Pierre Curie")
    _create(therapist, code="X_100", name="Emmy Noether")
    codes = [p["code"] for p in therapist.get("/api/patients").json()]
    assert sorted(codes) == ["LEFT-01", "RIGHT-02", "X_100"]

    def search(q: str) -> list[str]:
        response = therapist.get("/api/patients", params={"q": q})
        assert response.status_code == 200
        return sorted(p["code"] for p in response.json())

    assert search("curie") == ["LEFT-01", "RIGHT-02"]
    assert search("NOETHER") == ["X_100"]
    assert search("right") == ["RIGHT-02"]
    assert search("x_1") == ["X_100"]
    assert search("%") == []
    assert search("_") == ["X_100"]
    assert search("nobody") == []


# --- validation ------------------------------------------------------------------------------


def test_duplicate_code_is_a_conflict(therapist: TestClient) -> None:
    first = _create(therapist, code="DUP-1")
    stage_id = first["stage_id"]
    again = therapist.post(
        "/api/patients", json={"code": "DUP-1", "name": "B", "stage_id": stage_id}
    )
    assert again.status_code == 409
    assert "DUP-1" in again.json()["detail"]
    other_case = therapist.post(
        "/api/patients", json={"code": "dup-1", "name": "C", "stage_id": stage_id}
    )
    assert other_case.status_code == 409
    second = _create(therapist, code="DUP-2")
    renamed = therapist.patch(f"/api/patients/{second['id']}", json={"code": "DUP-1"})
    assert renamed.status_code == 409
    assert len(therapist.get("/api/patients").json()) == 2


def test_unknown_stage_is_refused(therapist: TestClient) -> None:
    response = therapist.post("/api/patients", json={"code": "P1", "name": "A", "stage_id": 987654})
    assert response.status_code == 422
    assert "stage" in response.json()["detail"]
    patient = _create(therapist)
    patched = therapist.patch(
        f"/api/patients/{patient['id']}", json={"stage_id": 987654, "reason": "test"}
    )
    assert patched.status_code == 422
    assert therapist.get(f"/api/patients/{patient['id']}").json()["stage_id"] == patient["stage_id"]


@pytest.mark.parametrize("a_h", [0.5, -0.001])
def test_out_of_range_a_h_is_refused_naming_it(therapist: TestClient, a_h: float) -> None:
    stage_id = _stages(therapist)["S1"]["id"]
    response = therapist.post(
        "/api/patients", json={"code": "P1", "name": "A", "stage_id": stage_id, "a_h": a_h}
    )
    assert response.status_code == 422
    assert response.json()["parameter"] == "a_h"
    assert "a_h" in response.json()["detail"]
    assert therapist.get("/api/patients").json() == []
    patient = _create(therapist)
    patched = therapist.patch(f"/api/patients/{patient['id']}", json={"a_h": a_h, "reason": "test"})
    assert patched.status_code == 422
    assert patched.json()["parameter"] == "a_h"
    assert therapist.get(f"/api/patients/{patient['id']}").json()["a_h"] is None


def test_unknown_override_key_is_refused(therapist: TestClient) -> None:
    stage_id = _stages(therapist)["S1"]["id"]
    for key in ("a_h", "force_limit", "colour"):
        response = therapist.post(
            "/api/patients",
            json={"code": "P1", "name": "A", "stage_id": stage_id, "overrides": {key: 1.0}},
        )
        assert response.status_code == 422, key
        assert key in response.json()["detail"]
    assert therapist.get("/api/patients").json() == []


@pytest.mark.parametrize(
    ("overrides", "name"),
    [
        ({"p": 0.5}, "p"),
        ({"k1": "stiff"}, "k1"),
        ({"beta": 3.0}, "beta"),
        ({"a_r_reading": "guess"}, "a_r_reading"),
        ({"h_t": True}, "h_t"),
        ({"w_s": 1e-4}, "w_s"),  # within BOUNDS, but switches within a tick at 1 kHz
    ],
)
def test_out_of_range_override_is_refused_naming_it(
    therapist: TestClient, overrides: dict[str, Any], name: str
) -> None:
    patient = _create(therapist)
    response = therapist.patch(
        f"/api/patients/{patient['id']}", json={"overrides": overrides, "reason": "test"}
    )
    assert response.status_code == 422
    assert name in response.json()["detail"]
    assert response.json().get("parameter", name) == name
    assert therapist.get(f"/api/patients/{patient['id']}").json()["overrides"] == {}


@pytest.mark.parametrize(
    "fields",
    [
        {"date_of_birth": (date.today() + timedelta(days=1)).isoformat()},
        {"date_of_birth": "1899-12-31"},
        {"code": "has space"},
        {"code": "x" * 33},
        {"code": ""},
        {"affected_side": "up"},
        {"name": ""},
        {"colour": "blue"},
    ],
)
def test_invalid_fields_are_refused(therapist: TestClient, fields: dict[str, Any]) -> None:
    stage_id = _stages(therapist)["S1"]["id"]
    body = {"code": "P1", "name": "A", "stage_id": stage_id, **fields}
    response = therapist.post("/api/patients", json=body)
    assert response.status_code == 422
    (name,) = fields
    problem = response.json()
    assert problem["type"] == "urn:rehab:problem:validation-error" and problem["status"] == 422
    assert any(name in error["loc"] or name in error["msg"] for error in problem["errors"])
    assert name in problem["detail"], "the sentence for the page names the field"
    patient = _create(therapist)
    assert therapist.patch(f"/api/patients/{patient['id']}", json=fields).status_code == 422


def test_future_date_of_birth_is_refused(therapist: TestClient) -> None:
    tomorrow = (date.today() + timedelta(days=1)).isoformat()
    response = therapist.post(
        "/api/patients",
        json={
            "code": "P1",
            "name": "A",
            "stage_id": _stages(therapist)["S1"]["id"],
            "date_of_birth": tomorrow,
        },
    )
    assert response.status_code == 422
    assert "future" in str(response.json()["detail"])
    today = _create(therapist, code="P2", date_of_birth=date.today().isoformat())
    assert today["date_of_birth"] == date.today().isoformat()


@pytest.mark.parametrize("name", ["code", "name", "stage_id", "overrides", "affected_side"])
def test_patch_cannot_null_a_required_field(therapist: TestClient, name: str) -> None:
    patient = _create(therapist)
    response = therapist.patch(f"/api/patients/{patient['id']}", json={name: None})
    assert response.status_code == 422
    assert therapist.get(f"/api/patients/{patient['id']}").json()[name] == patient[name]


# --- effective parameters --------------------------------------------------------------------


def test_effective_parameters_are_the_stages_by_default(therapist: TestClient) -> None:
    stage = _stages(therapist)["S2"]
    effective = _create(therapist, stage_id=stage["id"])["effective"]
    for name, value in stage["params"].items():
        assert effective["params"][name] == pytest.approx(value)
        assert effective["source"][name] == "stage"
    assert effective["radii"] == pytest.approx(_expected_radii(stage["params"]))
    assert effective["radii"] == pytest.approx(stage["radii"])


def test_effective_parameters_merge_stage_then_a_h_then_overrides(
    app: FastAPI, therapist: TestClient
) -> None:
    stage = _stages(therapist)["S3"]
    overrides = {"k1": 3500.0, "a": 800.0, "a_r_reading": "exact"}
    created = _create(therapist, stage_id=stage["id"], a_h=0.03, overrides=overrides)
    merged = {**stage["params"], "a_h": 0.03, **overrides}
    effective = created["effective"]
    _assert_same_params(effective["params"], merged)
    assert effective["radii"] == pytest.approx(_expected_radii(merged))
    assert effective["radii"]["a_h"] == 0.03
    assert effective["radii"] != pytest.approx(stage["radii"])
    patient_fields = {"a_h", *overrides}
    for name in stage["params"]:
        assert effective["source"][name] == ("patient" if name in patient_fields else "stage")
    with app.state.db.sessions() as db:
        patient = db.get(Patient, created["id"])
        assert patient is not None
        params = effective_params(patient)
    assert params == LawParams(**merged)


def test_changing_stage_keeps_the_patients_own_values(therapist: TestClient) -> None:
    stages = _stages(therapist)
    created = _create(therapist, stage_id=stages["S1"]["id"], a_h=0.015, overrides={"k1": 4500})
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"stage_id": stages["S5"]["id"], "reason": "test"}
    )
    assert response.status_code == 200, response.text
    effective = response.json()["effective"]
    merged = {**stages["S5"]["params"], "a_h": 0.015, "k1": 4500}
    _assert_same_params(effective["params"], merged)
    assert effective["radii"] == pytest.approx(_expected_radii(merged))
    cleared = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": None, "overrides": {}, "reason": "test"}
    )
    assert cleared.status_code == 200, cleared.text
    assert cleared.json()["a_h"] is None
    _assert_same_params(cleared.json()["effective"]["params"], stages["S5"]["params"])
    assert cleared.json()["effective"]["radii"] == pytest.approx(stages["S5"]["radii"])
    assert set(cleared.json()["effective"]["source"].values()) == {"stage"}


# --- update, archive, audit ------------------------------------------------------------------


def test_partial_update_changes_only_the_fields_sent(therapist: TestClient) -> None:
    created = _create(therapist, diagnosis="stroke", notes="n")
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"name": "Ada King", "reason": "married name"}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["name"] == "Ada King"
    for name in ("code", "diagnosis", "notes", "stage_id", "a_h", "overrides", "effective"):
        assert body[name] == created[name]
    assert body["live_config"]["sent"] is False
    assert therapist.get(f"/api/patients/{created['id']}").json()["name"] == "Ada King"
    (entry,) = _audit(therapist, created["id"], "patient_updated")
    assert entry["old"] == {"name": "Ada Lovelace"}
    assert entry["new"] == {"name": "Ada King"}
    assert entry["reason"] == "married name"
    assert entry["username"] == "tina"
    assert _audit(therapist, created["id"], "parameter_changed") == []


def test_a_h_change_leaves_a_parameter_trail(therapist: TestClient) -> None:
    created = _create(therapist)
    reason = "more free motion after week 3"
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.025, "reason": reason}
    )
    assert response.status_code == 200, response.text
    assert response.json()["effective"]["source"]["a_h"] == "patient"
    (entry,) = _audit(therapist, created["id"], "parameter_changed")
    assert entry["old"] == {"a_h": None}
    assert entry["new"] == {"a_h": 0.025}
    assert entry["reason"] == reason
    assert entry["username"] == "tina"
    assert entry["entity"] == "patient"
    assert entry["entity_id"] == str(created["id"])
    actions = [e["action"] for e in _audit(therapist, created["id"])]
    assert sorted(actions) == ["parameter_changed", "patient_created", "patient_updated"]


def test_stage_and_override_changes_are_parameter_changes(therapist: TestClient) -> None:
    stages = _stages(therapist)
    created = _create(therapist, stage_id=stages["S1"]["id"])
    body = {
        "stage_id": stages["S4"]["id"],
        "overrides": {"p": 2e-3},
        "notes": "x",
        "reason": "progressing",
    }
    assert therapist.patch(f"/api/patients/{created['id']}", json=body).status_code == 200
    (entry,) = _audit(therapist, created["id"], "parameter_changed")
    assert entry["old"] == {"stage_id": stages["S1"]["id"], "overrides": {}}
    assert entry["new"] == {"stage_id": stages["S4"]["id"], "overrides": {"p": 2e-3}}
    assert entry["reason"] == "progressing"
    (updated,) = _audit(therapist, created["id"], "patient_updated")
    assert set(updated["new"]) == {"stage_id", "overrides", "notes"}


def test_an_unchanged_patch_leaves_no_trail(therapist: TestClient) -> None:
    created = _create(therapist, a_h=0.02)
    response = therapist.patch(
        f"/api/patients/{created['id']}",
        json={"a_h": 0.02, "name": created["name"], "reason": "test"},
    )
    assert response.status_code == 200
    assert [e["action"] for e in _audit(therapist, created["id"])] == ["patient_created"]


def test_archive_and_unarchive(therapist: TestClient) -> None:
    created = _create(therapist, code="ARC-1")
    _create(therapist, code="KEEP-1")
    archived = therapist.post(f"/api/patients/{created['id']}/archive")
    assert archived.status_code == 200, archived.text
    assert archived.json()["archived"] is True
    assert [p["code"] for p in therapist.get("/api/patients").json()] == ["KEEP-1"]
    listed = therapist.get("/api/patients", params={"archived": "true"}).json()
    assert [p["code"] for p in listed] == ["ARC-1"]
    assert therapist.get(f"/api/patients/{created['id']}").json()["archived"] is True
    assert therapist.post(f"/api/patients/{created['id']}/archive").status_code == 409
    assert therapist.patch(f"/api/patients/{created['id']}", json={"name": "Z"}).status_code == 409
    unarchived = therapist.post(f"/api/patients/{created['id']}/unarchive")
    assert unarchived.status_code == 200
    assert unarchived.json()["archived"] is False
    assert sorted(p["code"] for p in therapist.get("/api/patients").json()) == ["ARC-1", "KEEP-1"]
    assert therapist.post(f"/api/patients/{created['id']}/unarchive").status_code == 409
    assert therapist.delete(f"/api/patients/{created['id']}").status_code == 405
    actions = [e["action"] for e in _audit(therapist, created["id"])]
    assert actions == ["patient_unarchived", "patient_archived", "patient_created"]


def test_admin_manages_patients_too(admin: TestClient) -> None:
    created = _create(admin)
    assert admin.get(f"/api/patients/{created['id']}").status_code == 200
    assert (
        admin.patch(
            f"/api/patients/{created['id']}", json={"a_h": 0.01, "reason": "test"}
        ).status_code
        == 200
    )


# --- roles -----------------------------------------------------------------------------------

ENDPOINTS: list[tuple[str, str, dict[str, Any] | None]] = [
    ("GET", "/api/patients", None),
    ("GET", "/api/patients?q=a&archived=true", None),
    ("POST", "/api/patients", {"code": "E1", "name": "Eve", "stage_id": 1}),
    ("GET", "/api/patients/{id}", None),
    ("PATCH", "/api/patients/{id}", {"a_h": 0.02, "reason": "r"}),
    ("POST", "/api/patients/{id}/archive", None),
    ("POST", "/api/patients/{id}/unarchive", None),
]


@pytest.mark.parametrize(("method", "path", "body"), ENDPOINTS)
def test_engineers_never_see_patients(
    therapist: TestClient, engineer: TestClient, method: str, path: str, body: Any
) -> None:
    created = _create(therapist)
    response = engineer.request(method, path.format(id=created["id"]), json=body)
    assert response.status_code == 403
    assert "Ada" not in response.text
    assert therapist.get(f"/api/patients/{created['id']}").json()["a_h"] is None


@pytest.mark.parametrize(("method", "path", "body"), ENDPOINTS)
def test_anonymous_is_refused(
    therapist: TestClient, anonymous: TestClient, method: str, path: str, body: Any
) -> None:
    created = _create(therapist)
    response = anonymous.request(method, path.format(id=created["id"]), json=body)
    assert response.status_code == 401
    assert "Ada" not in response.text


# --- live sessions ---------------------------------------------------------------------------


@dataclass
class Answer:
    accepted: bool
    reason: str


@dataclass
class FakeBridge:
    """Stands in for the Zenoh bridge: records configuration requests, answers as told."""

    answer: Answer | None = None
    calls: list[dict[str, Any]] = field(default_factory=list)
    running: bool = True
    broken: bool = False
    app: FastAPI | None = None

    def send_config(self, session: Any, params: LawParams, reason: str, user: str) -> Answer:
        call: dict[str, Any] = {"session": session.id, "params": params, "reason": reason}
        call["user"] = user
        if self.app is not None:  # what another connection sees while the rig is asked
            with self.app.state.db.sessions() as db:
                patient = db.get(Patient, session.patient_id)
                call["committed_a_h"] = patient.a_h if patient is not None else None
        self.calls.append(call)
        if self.broken:
            raise RuntimeError("zenoh session closed")
        if self.answer is None:
            raise TimeoutError("no answer")
        return self.answer

    def stop(self) -> None:
        pass


def _install(app: FastAPI, bridge: ConfigPort) -> None:
    """``bridge`` as the application's bridge: mypy checks that the fake implements the
    part of the bridge's port it stands in for (server.ports)."""
    app.state.bridge = bridge


def _running_session(app: FastAPI, patient_id: int, state: str = "running") -> str:
    session_id = str(uuid.uuid4())
    with app.state.db.sessions() as db:
        if db.get(Rig, "rig-1") is None:
            db.add(Rig(id="rig-1", name="Rig 1", online=True))
            db.flush()
        db.add(
            TherapySession(
                id=session_id,
                patient_id=patient_id,
                rig_id="rig-1",
                exercise={"kind": "circle"},
                params={},
                state=state,
            )
        )
        db.commit()
    return session_id


def test_no_live_session_means_nothing_sent(app: FastAPI, therapist: TestClient) -> None:
    bridge = FakeBridge(Answer(True, "applied"))
    _install(app, bridge)
    created = _create(therapist)
    _running_session(app, created["id"], state="completed")
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.02, "reason": "test"}
    )
    assert response.status_code == 200
    assert response.json()["live_config"]["sent"] is False
    assert response.json()["live_config"]["accepted"] is None
    assert bridge.calls == []


def test_a_running_session_gets_the_new_parameters(app: FastAPI, therapist: TestClient) -> None:
    bridge = FakeBridge(Answer(True, "applied at the next cycle"), app=app)
    _install(app, bridge)
    created = _create(therapist, overrides={"k1": 4200})
    session_id = _running_session(app, created["id"])
    renamed = therapist.patch(f"/api/patients/{created['id']}", json={"notes": "calm"})
    assert renamed.json()["live_config"]["sent"] is False
    assert bridge.calls == []
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.02, "reason": "wider band"}
    )
    assert response.status_code == 200, response.text
    assert response.json()["live_config"] == {
        "sent": True,
        "accepted": True,
        "reason": "applied at the next cycle",
    }
    (call,) = bridge.calls
    assert call["session"] == session_id
    assert call["reason"] == "wider band"
    assert call["user"] == "tina"
    assert call["committed_a_h"] is None, "nothing is saved until the rig has accepted"
    assert therapist.get(f"/api/patients/{created['id']}").json()["a_h"] == 0.02
    stage = _stages(therapist)["S2"]
    assert call["params"] == LawParams(**{**stage["params"], "a_h": 0.02, "k1": 4200})
    assert radii(call["params"]).as_dict() == pytest.approx(response.json()["effective"]["radii"])


def test_a_refusal_or_silence_of_the_rig_is_reported(app: FastAPI, therapist: TestClient) -> None:
    bridge = FakeBridge(Answer(False, "hand outside H-DR"))
    _install(app, bridge)
    created = _create(therapist)
    _running_session(app, created["id"])
    refused = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.02, "reason": "test"}
    )
    assert refused.status_code == 409
    assert "hand outside H-DR" in refused.json()["detail"]
    after = therapist.get(f"/api/patients/{created['id']}").json()
    assert after["a_h"] is None, "a refused change is not saved: record and rig agree"
    assert _audit(therapist, created["id"], "parameter_changed") == []
    bridge.answer = None
    silent = therapist.patch(f"/api/patients/{created['id']}", json={"a_h": 0.03, "reason": "test"})
    assert silent.status_code == 409 and "did not answer" in silent.json()["detail"]
    assert therapist.get(f"/api/patients/{created['id']}").json()["a_h"] is None
    assert len(bridge.calls) == 2


def test_without_a_bridge_a_running_session_is_not_sent(
    app: FastAPI, therapist: TestClient
) -> None:
    created = _create(therapist)
    _running_session(app, created["id"])
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.02, "reason": "test"}
    )
    assert response.status_code == 200
    assert response.json()["live_config"]["sent"] is False
    assert response.json()["a_h"] == 0.02


def test_a_patient_in_session_cannot_be_archived(app: FastAPI, therapist: TestClient) -> None:
    created = _create(therapist)
    _running_session(app, created["id"])
    response = therapist.post(f"/api/patients/{created['id']}/archive")
    assert response.status_code == 409
    assert "session" in response.json()["detail"]
    assert therapist.get(f"/api/patients/{created['id']}").json()["archived"] is False


@pytest.mark.parametrize("trouble", ["stopped", "broken"])
def test_a_bridge_in_trouble_does_not_lose_the_change(
    app: FastAPI, therapist: TestClient, trouble: str
) -> None:
    bridge = FakeBridge(
        Answer(True, "applied"), running=trouble != "stopped", broken=trouble == "broken"
    )
    _install(app, bridge)
    created = _create(therapist)
    _running_session(app, created["id"])
    response = therapist.patch(
        f"/api/patients/{created['id']}", json={"a_h": 0.02, "reason": "test"}
    )
    assert response.status_code == 200, response.text
    assert response.json()["live_config"]["sent"] is False
    assert response.json()["live_config"]["accepted"] is None
    assert therapist.get(f"/api/patients/{created['id']}").json()["a_h"] == 0.02
    assert len(_audit(therapist, created["id"], "parameter_changed")) == 1
    assert len(bridge.calls) == (1 if trouble == "broken" else 0)


@pytest.mark.parametrize(
    "change", [{"a_h": 0.02}, {"stage_id": 1}, {"overrides": {}}, {"a_h": 0.02, "reason": "  "}]
)
def test_a_change_of_the_therapy_needs_a_reason(
    therapist: TestClient, change: dict[str, Any]
) -> None:
    """a_h, the stage or the overrides change only with a reason for the audit trail (the
    dashboard asks for one; every other client must give one too); other fields need none."""
    created = _create(therapist)
    url = f"/api/patients/{created['id']}"
    response = therapist.patch(url, json=change)
    assert response.status_code == 422, response.text
    assert "reason is required" in response.json()["detail"]
    assert therapist.get(url).json() == created
    assert therapist.patch(url, json={"notes": "calm"}).status_code == 200


# --- the recommendation: an approval uses up its evidence ---------------------------------

_GOOD = {"time_fraction": {"H-DR": 0.9, "R-DR": 0.1}, "safety_stops": 0, "rms_error_m": 0.004}


def _sessions_at(app: FastAPI, patient_id: int, a_h: float, minutes: list[float]) -> None:
    """Finished sessions (good metrics, a minute long) started ``minutes`` from now."""
    from server.db import utcnow

    with app.state.db.writer() as db:
        if db.get(Rig, "rig-t") is None:
            db.add(Rig(id="rig-t"))
        for m in minutes:
            at = utcnow() + timedelta(minutes=m)
            db.add(
                TherapySession(
                    id=str(uuid.uuid4()), patient_id=patient_id, rig_id="rig-t", exercise={},
                    params={"a_h": a_h}, state="completed", reason="test", created_at=at,
                    started_at=at, ended_at=at, metrics=dict(_GOOD), created_by="tina",
                )
            )  # fmt: skip
        db.commit()


def _recommendation(client: TestClient, pid: int) -> dict[str, Any]:
    body: dict[str, Any] = client.get(f"/api/patients/{pid}/progress").json()
    return body


def test_an_approval_needs_new_sessions_before_the_next_one(
    app: FastAPI, therapist: TestClient
) -> None:
    """Three good sessions at 3.0 cm recommend 3.5 cm; once approved, the same sessions do
    not recommend 4.0 cm (they were run at 3.0): the next recommendation waits for three
    sessions at 3.5 cm, and the approval is audited once."""
    pid = _create(therapist, a_h=0.03)["id"]
    _sessions_at(app, pid, 0.03, [-30, -20, -10])
    first = _recommendation(therapist, pid)
    assert first["recommendation"]["change"] == "widen" and first["approved"] is None
    answer = {"recommended_a_h": 0.035, "change": "widen", "reason": "steady hand"}
    r = therapist.post(f"/api/patients/{pid}/recommendation/approve", json=answer)
    assert r.status_code == 200, r.text
    after = _recommendation(therapist, pid)
    rec = after["recommendation"]
    assert rec["change"] == "keep", rec
    assert "approved the last recommendation (3.0 cm → 3.5 cm)" in rec["reason"]
    assert "3 new sessions of at least a minute at this a_h (0 so far)" in rec["reason"]
    assert after["approved"]["username"] == "tina"
    assert after["approved"]["a_h_before"] == pytest.approx(0.03)
    assert len(after["sessions"]) == 3  # the history stays whole
    # Approving again on the same evidence (what the old page offered next) is refused.
    again = {"recommended_a_h": 0.04, "change": "widen"}
    r = therapist.post(f"/api/patients/{pid}/recommendation/approve", json=again)
    assert r.status_code == 409 and "nothing to answer" in r.text, r.text
    assert therapist.get(f"/api/patients/{pid}").json()["a_h"] == pytest.approx(0.035)
    audit = therapist.get(
        "/api/audit", params={"entity": "patient", "entity_id": str(pid), "limit": 50}
    ).json()
    approved = [a for a in audit if a["action"] == "recommendation_approved"]
    assert len(approved) == 1 and approved[0]["reason"] == "steady hand"
    assert approved[0]["new"]["recommended_a_h"] == pytest.approx(0.035)
    assert len(approved[0]["new"]["based_on"]) == 3
    assert len([a for a in audit if a["action"] == "parameter_changed"]) == 1
    # Two new sessions at 3.5 cm: still waiting; the third makes the next recommendation.
    _sessions_at(app, pid, 0.035, [1, 2])
    assert "(2 so far)" in _recommendation(therapist, pid)["recommendation"]["reason"]
    _sessions_at(app, pid, 0.035, [3])
    rec = _recommendation(therapist, pid)["recommendation"]
    assert rec["change"] == "widen" and rec["recommended_a_h"] == pytest.approx(0.04)
    assert "sessions 4 (" in rec["reason"], rec["reason"]  # numbered in the whole history
    r = therapist.post(f"/api/patients/{pid}/recommendation/approve", json=again)
    assert r.status_code == 200, r.text


# --- names read as they are stored -------------------------------------------------------

_HIDDEN = [*range(0x202A, 0x202F), *range(0x2066, 0x206A), 0x200B, 0x200C, 0x200D, 0x2060, 0xFEFF]


@pytest.mark.parametrize("mark", _HIDDEN, ids=lambda c: f"U+{c:04X}")
def test_a_name_with_a_direction_control_or_zero_width_character_is_refused(
    therapist: TestClient, mark: int
) -> None:
    name = f"Ada{chr(mark)}evE"
    r = therapist.post(
        "/api/patients",
        json={"code": "H-1", "name": name, "stage_id": _stages(therapist)["S2"]["id"]},
    )
    assert r.status_code == 422, r.text
    assert f"U+{mark:04X} at position 3" in r.text and "name" in r.text
    pid = _create(therapist, code="H-2")["id"]
    r = therapist.patch(f"/api/patients/{pid}", json={"name": name})
    assert r.status_code == 422 and f"U+{mark:04X}" in r.text, r.text
    assert therapist.get(f"/api/patients/{pid}").json()["name"] == "Ada Lovelace"


@given(
    before=st.text(st.characters(codec="utf-8", categories=("L", "M", "Zs")), max_size=20),
    mark=st.sampled_from(_HIDDEN),
    after=st.text(st.characters(codec="utf-8", categories=("L", "M")), max_size=20),
)
def test_any_name_holding_a_hidden_mark_is_refused_and_names_without_are_kept(
    before: str, mark: int, after: str
) -> None:
    """Letters of any script (with their combining marks and spaces) pass; the same with one
    bidirectional control or zero-width character anywhere is refused, naming it."""
    from pydantic import ValidationError

    from server.patients.schemas import PatientCreate

    plain = before + "x" + after
    assert PatientCreate(code="P", name=plain, stage_id=1).name == plain.strip()
    with pytest.raises(ValidationError) as refused:
        PatientCreate(code="P", name=before + chr(mark) + "x" + after, stage_id=1)
    assert f"U+{mark:04X}" in str(refused.value)


def test_a_patient_carries_the_stored_meaning_of_their_stage(therapist: TestClient) -> None:
    """The patient page shows what the stage means beside it: the stage's stored words."""
    stage = _stages(therapist)["S3"]
    created = _create(therapist, stage_id=stage["id"])
    got = therapist.get(f"/api/patients/{created['id']}").json()
    meaning = "2 cm of free motion around the path."
    assert got["stage_description"] == stage["description"] == meaning


@pytest.mark.parametrize(
    ("fields", "field", "words"),
    [
        ({"date_of_birth": "2999-01-01"}, "date_of_birth", "2999-01-01 is in the future"),
        ({"code": "P 7"}, "code", "may hold only letters, digits, '-' and '_' (no spaces)"),
        ({"name": "   "}, "name", "must not be empty"),
        ({"affected_side": "up"}, "affected_side", "must be one of 'left', 'right' or 'both'"),
        ({"date_of_birth": "yesterday"}, "date_of_birth", "must be a date (YYYY-MM-DD)"),
    ],
)
def test_refusals_are_in_words(
    therapist: TestClient, fields: dict[str, Any], field: str, words: str
) -> None:
    """pydantic's raw messages ("Value error, …", "String should match pattern '^[A-Z…'")
    never reach the page: each field's message is a sentence the form shows under it."""
    body = {"code": "P-1", "name": "Ada", "stage_id": _stages(therapist)["S1"]["id"], **fields}
    problem = therapist.post("/api/patients", json=body).json()
    [error] = [e for e in problem["errors"] if e["field"] == field]
    assert error["msg"] == words, error
    assert problem["detail"] == f"invalid request: {field}: {words}"
