"""Sessions through the API without a rig: cancel a created session, therapists' notes, live
parameter changes as the session's effective parameters, and stop / emergency stop when no
rig answers (the session is still closed on the server, and every attempt is audited)."""

from __future__ import annotations

from typing import Any, cast

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.sessions import service
from server.sessions.models import SessionState, TherapySession
from tests.server.insight_sessions import add_rig


def _patient(client: TestClient) -> int:
    stages = client.get("/api/stages").json()
    r = client.post(
        "/api/patients",
        json={"code": "P-9", "name": "Grace Hopper", "stage_id": stages[2]["id"]},
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _created(client: TestClient) -> dict[str, Any]:
    rig = add_rig(cast(FastAPI, client.app).state.db)
    r = client.post(
        "/api/sessions", json={"patient_id": _patient(client), "rig_id": rig, "start": False}
    )
    assert r.status_code == 201, r.text
    assert r.json()["state"] == "created"
    return dict(r.json())


def _actions(client: TestClient, session_id: str) -> list[str]:
    rows = client.get(f"/api/audit?entity=session&entity_id={session_id}").json()
    return [a["action"] for a in rows]


def _run(app: FastAPI, session_id: str) -> None:
    """Mark a session running, as a rig's confirmed start would."""
    with app.state.db.sessions() as db:
        row = db.get(TherapySession, session_id)
        assert row is not None
        row.state, row.first_seq = SessionState.RUNNING.value, 100
        db.commit()


def test_a_created_session_can_be_cancelled_once(therapist: TestClient, admin: TestClient) -> None:
    session = _created(therapist)
    r = therapist.post(f"/api/sessions/{session['id']}/cancel", json={"reason": "patient tired"})
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "cancelled" and r.json()["ended_at"] is not None
    again = therapist.post(f"/api/sessions/{session['id']}/cancel")
    assert again.status_code == 409 and "cancelled" in again.text
    start = therapist.post(f"/api/sessions/{session['id']}/start")
    assert start.status_code == 409
    assert "session_cancelled" in _actions(admin, session["id"])


def test_a_running_session_cannot_be_cancelled(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    session = _created(therapist)
    _run(app, session["id"])
    r = therapist.post(f"/api/sessions/{session['id']}/cancel")
    assert r.status_code == 409 and "running" in r.text
    assert engineer.post(f"/api/sessions/{session['id']}/cancel").status_code == 403


def test_notes_are_added_listed_audited_and_hidden_from_engineers(
    therapist: TestClient, engineer: TestClient, admin: TestClient
) -> None:
    session = _created(therapist)
    url = f"/api/sessions/{session['id']}/notes"
    r = therapist.post(url, json={"text": "  Good effort; shoulder pain at the end.  "})
    assert r.status_code == 201, r.text
    assert r.json()["text"] == "Good effort; shoulder pain at the end."
    assert r.json()["author"] == "tina"
    therapist.post(url, json={"text": "second\nline"})
    notes = therapist.get(url).json()
    assert [n["text"] for n in notes] == ["Good effort; shoulder pain at the end.", "second\nline"]
    detail = therapist.get(f"/api/sessions/{session['id']}").json()
    assert len(detail["notes"]) == 2
    assert engineer.get(url).status_code == 403
    assert engineer.get(f"/api/sessions/{session['id']}").json()["notes"] is None
    audit = admin.get(f"/api/audit?entity=session&entity_id={session['id']}").json()
    added = [a for a in audit if a["action"] == "session_note_added"]
    assert len(added) == 2 and "shoulder" not in str(added)


@pytest.mark.parametrize("text", ["", "   ", "a\x00b", "bell\x07", "x" * 4001])
def test_bad_notes_are_422(therapist: TestClient, text: str) -> None:
    session = _created(therapist)
    r = therapist.post(f"/api/sessions/{session['id']}/notes", json={"text": text})
    assert r.status_code == 422, r.text


def test_live_changes_become_the_session_parameters_and_progress_follows(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    session = _created(therapist)
    start_a_h = session["params"]["a_h"]
    _run(app, session["id"])
    with app.state.db.sessions() as db:
        row = db.get(TherapySession, session["id"])
        assert row is not None
        new = {**row.params, "a_h": start_a_h + 0.01}
        assert service.apply_param_change(
            db, row, seq=1500, t=1.5, params=new, user="tina", reason="doing well"
        )
        assert service.apply_param_change(db, row, seq=1600, t=1.6, params=new) is None
        newer = {**new, "a_h": start_a_h + 0.02}
        service.apply_param_change(db, row, seq=2500, t=2.5, params=newer)
        service.close_on_server(row, SessionState.STOPPED, "done")
        row.metrics = {"time_fraction": {"H-DR": 1.0}, "rms_error_m": 0.01, "safety_stops": 0}
        db.commit()
    detail = therapist.get(f"/api/sessions/{session['id']}").json()
    assert detail["params"]["a_h"] == pytest.approx(start_a_h + 0.02)
    changes = detail["param_changes"]
    assert [(c["seq"], c["t"]) for c in changes] == [(1500, 1.5), (2500, 2.5)]
    assert changes[0]["params"]["before"]["a_h"] == pytest.approx(start_a_h)
    assert changes[0]["reason"] == "doing well"
    hidden = engineer.get(f"/api/sessions/{session['id']}").json()["param_changes"]
    assert hidden[0]["reason"] == "" and hidden[0]["user"] == ""
    progress = therapist.get(f"/api/patients/{session['patient_id']}/progress").json()
    entry = progress["sessions"][0]
    assert entry["a_h"] == pytest.approx(start_a_h + 0.02)
    assert entry["a_h_start"] == pytest.approx(start_a_h)
    assert [c["seq"] for c in entry["a_h_changes"]] == [1500, 2500]
    assert progress["series"]["a_h"] == [pytest.approx(start_a_h + 0.02)]


@pytest.mark.parametrize("kind", ["stop", "estop"])
def test_stop_or_estop_with_no_rig_closes_the_session_on_the_server_and_is_audited(
    app: FastAPI, therapist: TestClient, admin: TestClient, kind: str
) -> None:
    session = _created(therapist)
    _run(app, session["id"])
    r = therapist.post(f"/api/sessions/{session['id']}/{kind}")
    assert r.status_code == 409 and "closed on the server" in r.text, r.text
    body = therapist.get(f"/api/sessions/{session['id']}").json()
    assert body["state"] == "aborted" and "tina" in body["reason"], body
    actions = _actions(admin, session["id"])
    assert {"emergency_stop" if kind == "estop" else "session_stopped", "session_aborted"} <= set(
        actions
    )


def test_a_rig_estop_that_reaches_no_rig_is_audited(admin: TestClient) -> None:
    r = admin.post("/api/rigs/rig-nowhere/estop")
    assert r.status_code == 409
    rows = admin.get("/api/audit?entity=rig&entity_id=rig-nowhere").json()
    assert [a["action"] for a in rows] == ["emergency_stop"]
    assert rows[0]["new"]["accepted"] is False and rows[0]["new"]["state"] == "unreachable"


def test_a_session_needs_a_known_rig_that_is_free(app: FastAPI, therapist: TestClient) -> None:
    """An unknown rig id is a 404 that creates nothing (no phantom rig in the list); a rig
    that runs a session is a 409 before anything is created."""
    from server.db import utcnow

    pid = _patient(therapist)
    r = therapist.post(
        "/api/sessions", json={"patient_id": pid, "rig_id": "no-such-rig", "start": False}
    )
    assert r.status_code == 404 and "not known" in r.json()["detail"], r.text
    assert therapist.get("/api/sessions").json() == []
    assert "no-such-rig" not in [x["id"] for x in therapist.get("/api/rigs").json()]
    rig = add_rig(app.state.db)
    first = therapist.post("/api/sessions", json={"patient_id": pid, "rig_id": rig, "start": False})
    assert first.status_code == 201, first.text
    with app.state.db.sessions() as s:
        row = s.get(TherapySession, first.json()["id"])
        assert row is not None
        row.state, row.started_at = SessionState.RUNNING.value, utcnow()
        s.commit()
    busy = therapist.post("/api/sessions", json={"patient_id": pid, "rig_id": rig, "start": False})
    assert busy.status_code == 409 and "busy with another session" in busy.json()["detail"]
    assert len(therapist.get("/api/sessions").json()) == 1


def test_each_live_change_carries_the_radii_before_and_after_it(
    app: FastAPI, therapist: TestClient
) -> None:
    """A change of ``a`` (the bands' stiffness shape) moves a_r and a_t with a_h unchanged:
    the review page cannot derive that from a_h, so each change carries the radii in force
    just before and from it on, from the full parameters (the law's own ``radii``)."""
    from controller.law import LawParams, radii
    from server.sessions.router import _law

    session = _created(therapist)
    _run(app, session["id"])
    with app.state.db.sessions() as db:
        row = db.get(TherapySession, session["id"])
        assert row is not None
        first = dict(row.params)
        steeper = {**first, "a": float(first.get("a", 30.0)) * 2.0}
        wider = {**steeper, "a_h": float(first["a_h"]) + 0.01, "h_t": 0.02}
        service.apply_param_change(db, row, seq=1000, t=1.0, params=steeper)
        service.apply_param_change(db, row, seq=2000, t=2.0, params=wider)
        service.close_on_server(row, SessionState.STOPPED, "done")
        db.commit()
    changes = therapist.get(f"/api/sessions/{session['id']}").json()["param_changes"]
    expected = [radii(_law(p)).as_dict() for p in (first, steeper, wider)]
    for change, before, after in zip(changes, expected[:-1], expected[1:], strict=True):
        assert change["radii_before"] == pytest.approx(before)
        assert change["radii_after"] == pytest.approx(after)
    assert expected[1]["a_h"] == expected[0]["a_h"] and expected[1]["a_r"] < expected[0]["a_r"]
    assert isinstance(_law(first), LawParams)
