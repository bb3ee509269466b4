"""The dashboard's own endpoints: answering the recommended next a_h (dismiss, approve:
therapists only, audited, refused in words when stale or malformed), the review page's
overview (min/max decimation keeps every spike) and the rigs' arm geometry."""

from __future__ import annotations

import json
import uuid
from datetime import timedelta
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from server.db import utcnow
from server.rigs.models import Rig
from server.sessions.models import SessionEvent
from server.sessions.service import envelope
from tests.server.insight_sessions import add_chunks

GOOD = {"time_fraction": {"H-DR": 0.9, "R-DR": 0.1}, "safety_stops": 0, "rms_error_m": 0.004}
STOPPED = {"time_fraction": {"H-DR": 0.9, "R-DR": 0.1}, "safety_stops": 1, "rms_error_m": 0.004}


def add_finished_sessions(
    app: FastAPI, patient_id: int, metrics: list[dict[str, Any]], a_h: float = 0.03
) -> list[str]:
    """Completed sessions of a patient with the given metrics (oldest first), no telemetry:
    what the recommendation reads. Their ids."""
    from server.db import utcnow
    from server.rigs.models import Rig
    from server.sessions.models import SessionState, TherapySession

    ids = []
    with app.state.db.writer() as db:
        if db.get(Rig, "rig-t") is None:
            db.add(Rig(id="rig-t"))
        start = utcnow()
        n = db.query(TherapySession).filter(TherapySession.patient_id == patient_id).count()
        for i, m in enumerate(metrics):
            at = start + timedelta(minutes=n + i)
            sid = str(uuid.uuid4())
            db.add(
                TherapySession(
                    id=sid, patient_id=patient_id, rig_id="rig-t", exercise={},
                    params={"a_h": a_h}, state=SessionState.COMPLETED.value, reason="test",
                    created_at=at, started_at=at, ended_at=at, metrics=dict(m),
                    created_by="tina",
                )
            )  # fmt: skip
            ids.append(sid)
        db.commit()
    return ids


def _patient(client: TestClient, a_h: float = 0.03) -> int:
    stage = client.get("/api/stages").json()[0]["id"]
    r = client.post(
        "/api/patients",
        json={"code": f"R-{uuid.uuid4().hex[:6]}", "name": "Ada", "stage_id": stage, "a_h": a_h},
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _answer(client: TestClient, pid: int) -> dict[str, Any]:
    rec = client.get(f"/api/patients/{pid}/progress").json()["recommendation"]
    return {"recommended_a_h": rec["recommended_a_h"], "change": rec["change"]}


def _audit(client: TestClient, pid: int, action: str) -> list[dict[str, Any]]:
    rows = client.get(
        "/api/audit", params={"entity": "patient", "entity_id": str(pid), "limit": 100}
    ).json()
    return [a for a in rows if a["action"] == action]


def test_a_dismissal_is_audited_and_lasts_until_the_recommendation_differs(
    app: FastAPI, therapist: TestClient
) -> None:
    pid = _patient(therapist)
    add_finished_sessions(app, pid, [GOOD, GOOD, GOOD])
    progress = therapist.get(f"/api/patients/{pid}/progress").json()
    assert progress["recommendation"]["change"] == "widen"
    assert progress["dismissed"] is None
    body = _answer(therapist, pid) | {"reason": "shoulder pain today"}

    r = therapist.post(f"/api/patients/{pid}/recommendation/dismiss", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["dismissed"]["username"] == "tina"
    [row] = _audit(therapist, pid, "recommendation_dismissed")
    assert row["username"] == "tina" and row["reason"] == "shoulder pain today"
    assert row["new"]["recommended_a_h"] == body["recommended_a_h"]
    assert row["new"]["change"] == "widen" and len(row["new"]["based_on"]) == 3
    # Still dismissed on the next visit; a_h is not changed.
    again = therapist.get(f"/api/patients/{pid}/progress").json()
    assert again["dismissed"]["reason"] == "shoulder pain today"
    assert therapist.get(f"/api/patients/{pid}").json()["a_h"] == pytest.approx(0.03)
    assert _audit(therapist, pid, "parameter_changed") == []

    # A new session makes a new recommendation (narrow after a stop): shown again.
    add_finished_sessions(app, pid, [STOPPED])
    after = therapist.get(f"/api/patients/{pid}/progress").json()
    assert after["recommendation"]["change"] == "narrow"
    assert after["dismissed"] is None


@pytest.mark.parametrize(
    ("patch", "status", "words"),
    [
        ({"change": "keep"}, 422, "change"),
        ({"change": None}, 422, "change"),
        ({"recommended_a_h": "3 cm"}, 422, "recommended_a_h"),
        ({"recommended_a_h": 5.0}, 422, "recommended_a_h"),
        ({"reason": "x" * 501}, 422, "reason"),
        ({"extra": 1}, 422, "extra"),
        ({"recommended_a_h": 0.02}, 409, "has changed"),
        ({"change": "narrow"}, 409, "has changed"),
    ],
)
def test_bad_or_stale_answers_are_refused_in_words(
    app: FastAPI, therapist: TestClient, patch: dict[str, Any], status: int, words: str
) -> None:
    pid = _patient(therapist)
    add_finished_sessions(app, pid, [GOOD, GOOD, GOOD])
    body = {k: v for k, v in (_answer(therapist, pid) | patch).items() if v is not None}
    for action in ("dismiss", "approve"):
        r = therapist.post(f"/api/patients/{pid}/recommendation/{action}", json=body)
        assert r.status_code == status, r.text
        assert words in r.text
    assert _audit(therapist, pid, "recommendation_dismissed") == []
    assert _audit(therapist, pid, "parameter_changed") == []


def test_nothing_to_answer_and_unknown_patient(app: FastAPI, therapist: TestClient) -> None:
    pid = _patient(therapist)
    add_finished_sessions(app, pid, [GOOD])  # fewer than 3 sessions: keep
    body = {"recommended_a_h": 0.03, "change": "widen"}
    r = therapist.post(f"/api/patients/{pid}/recommendation/dismiss", json=body)
    assert r.status_code == 409 and "keep a_h" in r.text
    r = therapist.post("/api/patients/999999/recommendation/dismiss", json=body)
    assert r.status_code == 404, r.text
    r = therapist.post("/api/patients/0/recommendation/dismiss", json=body)
    assert r.status_code == 422, r.text


def test_engineers_and_anonymous_are_refused(
    app: FastAPI, therapist: TestClient, engineer: TestClient, anonymous: TestClient
) -> None:
    pid = _patient(therapist)
    add_finished_sessions(app, pid, [GOOD, GOOD, GOOD])
    body = _answer(therapist, pid)
    for action in ("dismiss", "approve"):
        url = f"/api/patients/{pid}/recommendation/{action}"
        assert engineer.post(url, json=body).status_code == 403
        assert anonymous.post(url, json=body).status_code == 401
    assert _audit(therapist, pid, "recommendation_dismissed") == []


def test_approve_is_one_audited_change_of_a_h(app: FastAPI, therapist: TestClient) -> None:
    pid = _patient(therapist)
    add_finished_sessions(app, pid, [GOOD, GOOD, GOOD])
    body = _answer(therapist, pid)
    r = therapist.post(f"/api/patients/{pid}/recommendation/approve", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["patient"]["a_h"] == pytest.approx(body["recommended_a_h"])
    [row] = _audit(therapist, pid, "parameter_changed")
    assert row["old"] == {"a_h": 0.03} and row["new"] == {"a_h": body["recommended_a_h"]}
    assert row["reason"].startswith("recommendation approved (widen 3.0 → 3.5 cm)")
    # The same answer again is stale: the recommendation now starts from the new a_h.
    again = therapist.post(f"/api/patients/{pid}/recommendation/approve", json=body)
    assert again.status_code == 409, again.text
    assert len(_audit(therapist, pid, "parameter_changed")) == 1


@settings(max_examples=60, deadline=None)
@given(
    values=hnp.arrays(np.float64, st.integers(1, 3000), elements=st.floats(-1e3, 1e3)),
    buckets=st.integers(1, 400),
)
def test_envelope_keeps_every_extreme(values: np.ndarray, buckets: int) -> None:
    """Whatever the data and the width, the decimated series has the same minimum and
    maximum as the data, at most two points per bucket, and its times never go back."""
    t = np.arange(values.size, dtype=np.float64) * 0.02
    out = envelope(t, {"v": values}, buckets)
    assert out["v"].max() == values.max() and out["v"].min() == values.min()
    assert out["t"].size == out["v"].size <= max(values.size, 2 * buckets)
    assert np.all(np.diff(out["t"]) >= 0)
    # Every point is a real sample of the data.
    assert np.isin(out["v"], values).all()


def test_overview_is_one_answer_sized_to_the_chart(app: FastAPI, therapist: TestClient) -> None:
    """A stored session with a one-sample force spike: the overview keeps the spike, has at
    most two points per pixel and the trace's band is the outermost of what it covers."""
    from controller.protocol.telemetry import SAMPLE_DTYPE
    from server.sessions.store import SUMMARY_STRIDE

    pid = _patient(therapist)
    [sid] = add_finished_sessions(app, pid, [GOOD])
    n = 200_000  # 200 s at 1 kHz
    samples = np.zeros(n, dtype=SAMPLE_DTYPE)
    samples["seq"] = np.arange(n)
    samples["t"] = np.arange(n) * 1e-3 + 50.0
    samples["x"] = [0.0, 0.45]
    samples["x_des"] = [0.0, 0.45]
    samples["f_h"][:, 0] = 1.0
    spike = 123_460  # a multiple of SUMMARY_STRIDE: in the 50 Hz summary
    assert spike % SUMMARY_STRIDE == 0
    samples["f_h"][spike, 0] = 40.0
    samples["region"][spike] = 2
    with app.state.db.writer() as db:
        add_chunks(db, sid, samples)
        db.commit()
    r = therapist.get(f"/api/sessions/{sid}/overview", params={"width": 300, "trace_points": 500})
    assert r.status_code == 200, r.text
    body = r.json()
    charts = body["charts"]
    assert len(charts["t"]) <= 600 and len(charts["t"]) == len(charts["force_n"])
    assert max(charts["force_n"]) == pytest.approx(40.0)
    assert charts["t"][0] == 0.0 and body["t0"] == pytest.approx(50.0)
    assert len(body["trace"]["x"]) <= 500 and max(body["trace"]["region"]) == 2
    assert set(body["radii"]) >= {"a_h", "a_r", "a_t"}
    # The same answer again (from the cache) is identical.
    assert therapist.get(
        f"/api/sessions/{sid}/overview", params={"width": 300, "trace_points": 500}
    ).json() == json.loads(r.text)
    for bad in ({"width": 5}, {"width": "wide"}, {"trace_points": 10**9}):
        assert therapist.get(f"/api/sessions/{sid}/overview", params=bad).status_code == 422
    assert therapist.get(f"/api/sessions/{uuid.uuid4()}/overview").status_code == 404


def test_rigs_carry_the_arm_geometry(app: FastAPI, engineer: TestClient) -> None:
    """Without the rig's own links in its status, the nominal arm, said so."""
    from server.rigs.models import Rig

    with app.state.db.writer() as db:
        db.add(Rig(id="rig-g"))
        db.commit()
    [rig] = [r for r in engineer.get("/api/rigs").json() if r["id"] == "rig-g"]
    g = rig["geometry"]
    assert g["source"] == "nominal"
    assert g["reach_max_m"] == pytest.approx(g["l1_m"] + g["l2_m"])
    assert g["reach_min_m"] == pytest.approx(abs(g["l1_m"] - g["l2_m"]))
    assert g["base_m"] == [0.0, 0.0] and g["margin_m"] > 0


def test_a_rig_that_reports_its_links_is_drawn_with_them() -> None:
    from types import SimpleNamespace

    from server.rigs.router import geometry_of

    g = geometry_of(SimpleNamespace(arm=(0.30, 0.35)))
    assert g.source == "rig" and g.reach_max_m == pytest.approx(0.65)
    assert g.reach_min_m == pytest.approx(0.05)
    assert geometry_of(SimpleNamespace(arm=(0.0, 0.4))).source == "nominal"


def test_each_listed_session_says_whether_it_counts_for_progress(
    app: FastAPI, therapist: TestClient
) -> None:
    """One rule for what counts (the recommendation's): a minute's session recorded at 1 kHz
    (59.999 s from first to last sample) counts; 30 s does not; the list says which, so
    that the patients list's trend needs no rule of its own."""
    pid = _patient(therapist)
    minute = {**GOOD, "duration_s": 59.999}
    short = {**GOOD, "duration_s": 30.0}
    ids = add_finished_sessions(app, pid, [minute, short, minute, minute])
    listed = {s["id"]: s for s in therapist.get(f"/api/sessions?patient_id={pid}").json()}
    assert [listed[i]["counts_in_progress"] for i in ids] == [True, False, True, True]
    # The recommendation counted the same three (3 finished: it may widen, not "not enough").
    rec = therapist.get(f"/api/patients/{pid}/progress").json()["recommendation"]
    assert "not enough sessions" not in rec["reason"], rec["reason"]


def _rig_events(app: FastAPI, rig: str, events: list[tuple[str | None, str, str]]) -> None:
    """Events (session id or None, kind, detail) a rig reported, oldest first."""
    with app.state.db.writer() as db:
        if db.get(Rig, rig) is None:
            db.add(Rig(id=rig))
        start = utcnow()
        for i, (sid, kind, detail) in enumerate(events):
            db.add(
                SessionEvent(
                    session_id=sid, rig_id=rig, kind=kind, seq=i, t=float(i), detail=detail,
                    snapshot={}, received_at=start + timedelta(seconds=i),
                )
            )  # fmt: skip
        db.commit()


def test_a_rigs_stops_include_its_watchdog_faults_outside_sessions(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    """The rig page's "Recent stops and faults" lists every fault the rig reported, as
    /metrics counts them (rehab_loop_faults), also those outside a session, which the list
    of sessions cannot show; newest first, no patient data; other events left out."""
    pid = _patient(therapist)
    [sid] = add_finished_sessions(app, pid, [GOOD])
    _rig_events(app, "rig-t", [
        (None, "fault", "stale sensor data"),
        (sid, "config_applied", "request 1: applied"),
        (sid, "fault", "loop watchdog expired: torque off"),
        (sid, "emergency_stop", "emergency stop (category 1)"),
    ])  # fmt: skip
    r = engineer.get("/api/rigs/rig-t/stops")
    assert r.status_code == 200, r.text
    got = [(e["kind"], e["detail"], e["session_id"]) for e in r.json()]
    assert got == [
        ("emergency_stop", "emergency stop (category 1)", sid),
        ("fault", "loop watchdog expired: torque off", sid),
        ("fault", "stale sensor data", None),
    ]
    assert engineer.get("/api/rigs/rig-t/stops?limit=1").json()[0]["kind"] == "emergency_stop"
    assert engineer.get("/api/rigs/no-such-rig/stops").status_code == 404
