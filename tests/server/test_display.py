"""The patient's screen's API: pairing (therapists only, audited), the display-only
capability (one rig's display stream, nothing else: no patient record, no command),
pairing codes, unpairing that ends a running stream, and the repetition counter."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.protocol.messages import Exercise
from controller.protocol.telemetry import SAMPLE_DTYPE
from server.auth import stopcap
from server.display import capability
from server.display.progress import Progress
from server.viewer.geometry import path_points
from tests.runtime.conftest import free_port
from tests.server.conftest import SECRET
from tests.server.test_dashboard_api import add_finished_sessions

RIG = "rig-d"


@pytest.fixture
def rigs(app: FastAPI) -> None:
    from server.rigs.models import Rig

    with app.state.db.writer() as db:
        db.add_all([Rig(id=RIG, name=RIG), Rig(id="rig-other", name="rig-other")])
        db.commit()


def _audit(admin: TestClient, action: str) -> list[dict[str, Any]]:
    rows = admin.get("/api/audit", params={"action": action}).json()
    return [r for r in rows if r["action"] == action]


def test_only_therapists_and_admins_pair_a_screen_and_it_is_audited(
    rigs: None, anonymous: TestClient, engineer: TestClient, therapist: TestClient,
    admin: TestClient,
) -> None:  # fmt: skip
    assert anonymous.post(f"/api/display/{RIG}/pair").status_code == 401
    assert engineer.post(f"/api/display/{RIG}/pair").status_code == 403
    assert therapist.post("/api/display/rig-nowhere/pair").status_code == 404
    r = therapist.post(f"/api/display/{RIG}/pair")
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["link"] == f"/display/{RIG}#cap={body['token']}"
    assert len(body["code"]) == 9 and body["code"][4] == "-"
    assert 0 < body["code_expires_in_s"] <= 600 < body["expires_in_s"]
    assert therapist.get(f"/api/display/{RIG}/pair").json()["screens"] == 1
    rows = _audit(admin, "display.pair")
    assert [(x["username"], x["entity_id"]) for x in rows] == [("tina", RIG)]
    assert body["pairing"] in json.dumps(rows[0])


def _patient_and_session(app: FastAPI, therapist: TestClient) -> tuple[int, str]:
    stage = therapist.get("/api/stages").json()[0]["id"]
    body = {"code": "D-1", "name": "Ada Display", "stage_id": stage}
    r = therapist.post("/api/patients", json=body)
    assert r.status_code == 201, r.text
    pid = int(r.json()["id"])
    (sid,) = add_finished_sessions(app, pid, [{"samples": 1}])
    return pid, sid


def _requests(pid: int, sid: str) -> list[tuple[str, str, dict[str, Any] | None]]:
    """Every kind of thing the screen must not do: read a patient record or a session, send
    a command to a rig, change parameters, pair or unpair, read the audit trail."""
    return [
        ("GET", "/api/patients", None),
        ("GET", f"/api/patients/{pid}", None),
        ("GET", f"/api/patients/{pid}/progress", None),
        ("GET", "/api/sessions", None),
        ("GET", f"/api/sessions/{sid}", None),
        ("GET", f"/api/sessions/{sid}/series", None),
        ("GET", f"/api/sessions/{sid}/export.csv", None),
        ("PATCH", f"/api/patients/{pid}", {"a_h": 0.05, "reason": "from the screen"}),
        ("POST", "/api/sessions", {"patient_id": pid, "rig_id": RIG}),
        ("POST", f"/api/sessions/{sid}/start", None),
        ("POST", f"/api/sessions/{sid}/stop", {"reason": "from the screen"}),
        ("POST", f"/api/sessions/{sid}/estop", {"reason": "from the screen"}),
        ("POST", f"/api/rigs/{RIG}/estop", {"reason": "from the screen"}),
        ("POST", f"/api/rigs/{RIG}/reset", {"reason": "from the screen"}),
        ("POST", f"/api/display/{RIG}/pair", None),
        ("DELETE", f"/api/display/{RIG}/pair", None),
        ("GET", "/api/audit", None),
        ("GET", "/api/auth/me", None),
    ]


def test_the_display_capability_reads_no_patient_data_and_sends_no_command(
    app: FastAPI, rigs: None, therapist: TestClient, admin: TestClient
) -> None:
    pid, sid = _patient_and_session(app, therapist)
    token = therapist.post(f"/api/display/{RIG}/pair").json()["token"]
    requests = _requests(pid, sid)
    # Canary: each request is a real one that a signed-in admin gets past authentication
    # with (so a 401 below is the capability refused, not a wrong address).
    for method, path, body in requests:
        if method == "DELETE":
            continue  # (would unpair the screen this test holds)
        r = admin.request(method, path, json=body)
        assert r.status_code != 401, (method, path, r.status_code, r.text)
    # The capability itself works (on its own route).
    with TestClient(app) as screen:
        shapes = [
            {capability.HEADER: token},
            {"Authorization": f"Bearer {token}"},
            {stopcap.HEADER: token},
            {capability.HEADER: token, "X-CSRF-Token": "x"},
        ]
        for headers in shapes:
            for method, path, body in requests:
                r = screen.request(method, path, json=body, headers=headers)
                assert r.status_code == 401, (headers, method, path, r.status_code, r.text)
                assert "Ada" not in r.text
    # Nothing was paired or unpaired by the screen: the therapist's and the admin's canary.
    assert therapist.get(f"/api/display/{RIG}/pair").json()["screens"] == 2


def test_the_capability_is_refused_for_another_rig_tampered_expired_or_of_another_kind(
    app: FastAPI, rigs: None, therapist: TestClient
) -> None:
    token = therapist.post(f"/api/display/{RIG}/pair").json()["token"]
    with TestClient(app) as screen:

        def status(t: str, rig: str = RIG) -> int:
            r = screen.get(f"/api/display/{rig}/stream", headers={capability.HEADER: t})
            return int(r.status_code)

        assert status(token, "rig-other") == 403
        assert status(token[:-2] + ("00" if token[-2:] != "00" else "11")) == 401
        assert status("") == 401
        # Well signed but expired; well signed for a pairing this server never made.
        pairings = capability.Pairings(SECRET)
        p, _ = pairings.pair(RIG, "tina")
        assert status(capability.issue(SECRET, RIG, p.id, time.time() - 1)) == 401
        assert status(capability.issue(SECRET, RIG, "never-made", time.time() + 60)) == 401
        # Another server's secret; a stop-only capability of the same server.
        assert status(capability.issue("x" * 40, RIG, p.id, time.time() + 60)) == 401
        stop, _ = stopcap.issue(SECRET, user_id=1, username="tina", sign_in=1, rigs=[RIG])
        assert status(stop) == 401


def _serve(app: FastAPI) -> tuple[str, uvicorn.Server, threading.Thread]:
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    end = time.monotonic() + 20.0
    while not server.started:
        assert time.monotonic() < end and thread.is_alive(), "the server did not start"
        time.sleep(0.05)
    return f"http://127.0.0.1:{port}", server, thread


@pytest.fixture
def served(app: FastAPI) -> Iterator[str]:
    base, server, thread = _serve(app)
    try:
        yield base
    finally:
        server.should_exit = True
        thread.join(timeout=15.0)


def _events(lines: Iterator[str]) -> Iterator[dict[str, Any]]:
    for line in lines:
        if line.startswith("data:"):
            yield json.loads(line[5:])


def test_unpairing_ends_the_open_stream_and_refuses_the_capability_after(
    rigs: None, served: str, therapist: TestClient, admin: TestClient
) -> None:
    token = therapist.post(f"/api/display/{RIG}/pair").json()["token"]
    headers = {capability.HEADER: token}
    with httpx.Client(base_url=served, timeout=20.0) as screen:
        with screen.stream("GET", f"/api/display/{RIG}/stream", headers=headers) as r:
            assert r.status_code == 200
            events = _events(r.iter_lines())
            first = next(events)  # canary: the stream is alive and says only this
            assert first == {"type": "frame", "state": "unknown", "session": False}
            unpaired = therapist.delete(f"/api/display/{RIG}/pair")
            assert unpaired.json() == {"rig_id": RIG, "unpaired": 1}
            rest = [e["type"] for e in events]
        assert rest[-1] == "unpaired" and set(rest[:-1]) <= {"frame"}
        again = screen.get(f"/api/display/{RIG}/stream", headers=headers)
        assert again.status_code == 401 and "unpaired" in again.text
    rows = _audit(admin, "display.unpair")
    assert [(x["username"], x["entity_id"]) for x in rows] == [("tina", RIG)]


def test_a_pairing_code_is_claimed_once_for_its_rig_and_audited(
    app: FastAPI, rigs: None, therapist: TestClient, admin: TestClient
) -> None:
    code = therapist.post(f"/api/display/{RIG}/pair").json()["code"]
    with TestClient(app) as screen:
        wrong = screen.post("/api/display/claim", json={"code": "AAAA-AAAA"})
        assert wrong.status_code == 404 and "code" in wrong.json()["detail"]
        r = screen.post("/api/display/claim", json={"code": code.lower().replace("-", " ")})
        assert r.status_code == 200, r.text
        assert r.json()["rig_id"] == RIG
        token = r.json()["token"]
        assert screen.post("/api/display/claim", json={"code": code}).status_code == 404
        # The claimed token is a display capability for that rig (403 for another).
        other = screen.get("/api/display/rig-other/stream", headers={capability.HEADER: token})
        assert other.status_code == 403
        assert screen.get("/api/patients", headers={capability.HEADER: token}).status_code == 401
    rows = _audit(admin, "display.claim")
    assert [x["entity_id"] for x in rows] == [RIG]


def test_wrong_codes_are_throttled() -> None:
    pairings = capability.Pairings(SECRET)
    p, _ = pairings.pair(RIG, "tina")
    for _ in range(capability.CLAIM_FAILURES_PER_MIN):
        with pytest.raises(Exception, match="no screen waits"):
            pairings.claim("WRONGCOD")
    with pytest.raises(Exception, match="too many"):
        pairings.claim(p.code)  # even the right one, until the minute has passed
    assert pairings.claim(p.code, now=time.time() + 61)[0].id == p.id


# --- the repetition counter -----------------------------------------------------------------


def _run(ex: Exercise, laps: float, per_lap: int, approach: int = 30) -> np.ndarray:
    """Samples whose desired point approaches the path's start from 5 cm across it, then goes
    ``laps`` times around it (``per_lap`` samples a lap, 20 ms apart, w = 1)."""
    from controller.paths.trajectories import build_trajectory

    traj = build_trajectory(ex)
    span = 2 * math.pi
    n = int(laps * per_lap)
    phi = np.linspace(0.0, laps * span, n + 1)
    path, _, _ = traj.path(phi)
    start = np.asarray(path[0])
    ahead, _, _ = traj.path(np.array([0.0, 1e-3]))
    tangent = np.asarray(ahead[1]) - np.asarray(ahead[0])
    normal = np.array([-tangent[1], tangent[0]]) / np.hypot(*tangent)  # across the path
    lead = start + np.linspace(1.0, 0.0, approach)[:, None] * 0.05 * normal
    xs = np.concatenate([lead, np.asarray(path)])
    s = np.zeros(len(xs), dtype=SAMPLE_DTYPE)
    s["seq"] = np.arange(len(xs)) * 20
    s["t"] = np.arange(len(xs)) * 0.02
    s["x_des"] = xs
    s["w"] = 1.0
    s["region"] = 0
    return s


@settings(max_examples=25, deadline=None)
@given(
    kind=st.sampled_from(["circle", "ellipse", "figure8", "line"]),
    laps=st.floats(0.0, 4.0),
    per_lap=st.integers(60, 400),
    batch=st.integers(1, 7),
)
def test_repetitions_follow_the_desired_point_around_the_path(
    kind: str, laps: float, per_lap: int, batch: int
) -> None:
    size = {"circle": (0.1, 0.1), "ellipse": (0.12, 0.07), "figure8": (0.2, 0.12),
            "line": (0.12, 0.12)}[kind]  # fmt: skip
    ex = Exercise(kind=kind, size=size, period=8.0, repetitions=5)  # type: ignore[arg-type]
    samples = _run(ex, laps, per_lap)
    points, closed = path_points(ex)
    p = Progress(points, closed, ex.period, repetitions=5)
    for i in range(0, len(samples), batch):
        p.feed(samples[i : i + batch])
    p.feed(samples)  # fed again: nothing counts twice
    # to the path's sampling: two samples of a lap (a line's turn-around is two samples wide)
    assert abs(p.laps - laps) < 0.03 + 2.0 / per_lap, (p.laps, laps)
    slack = 0.02 + 2.0 / per_lap
    assert min(5, int(laps - slack)) <= p.done <= min(5, int(laps + slack)), (p.done, laps)
    on_path = (len(samples) - 30) * 0.02  # counting starts up to 0.1 s before the path
    assert on_path - 0.001 <= p.tau <= on_path + 0.1 + 0.001, (p.tau, on_path)
    assert p.time_left() == pytest.approx(max(0.0, (5 - p.laps) * 8.0))


def test_a_timed_exercise_counts_down_its_path_time_and_the_free_band() -> None:
    ex = Exercise(kind="circle", size=(0.1, 0.1), period=8.0, duration=60.0)
    samples = _run(ex, 1.0, 500)
    samples["w"][-100:] = 0.0  # paused in the safety stop's region: the clock halts
    samples["region"][-100:] = 2
    points, closed = path_points(ex)
    p = Progress(points, closed, ex.period, duration=ex.duration)
    p.feed(samples)
    path_s = (len(samples) - 30 - 100) * 0.02
    assert 60.0 - path_s - 0.101 <= (p.time_left() or 0.0) <= 60.0 - path_s + 0.001
    assert p.in_free == pytest.approx((len(samples) - 1 - 100) * 0.02, abs=0.03)
    assert p.total == pytest.approx((len(samples) - 1) * 0.02)


def test_stored_summaries_without_w_are_counted_too() -> None:
    """A screen opened mid-session starts from the stored 50 Hz summaries, which carry no
    ``w``: they count, their clock running outside the safety stop's region."""
    from server.sessions.store import SUMMARY_DTYPE

    ex = Exercise(kind="circle", size=(0.1, 0.1), period=8.0, repetitions=5)
    full = _run(ex, 1.5, 400)
    full["region"][-50:] = 3  # the last second held in SS-SR
    stored = np.zeros(len(full), dtype=SUMMARY_DTYPE)
    for name in ("seq", "t", "x_des", "region"):
        stored[name] = full[name]
    points, closed = path_points(ex)
    p = Progress(points, closed, ex.period, repetitions=5)
    p.feed(stored)
    assert abs(p.laps - 1.5) < 0.03 and p.done == 1
    on_path = (len(full) - 30 - 50) * 0.02
    assert on_path - 0.001 <= p.tau <= on_path + 0.1 + 0.001, (p.tau, on_path)
