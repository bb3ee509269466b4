"""The whole chain on loopback: a simulated rig's controller, the server's Zenoh bridge and
its API — sessions recorded with zero missing samples, also across a server restart."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import SecretStr

from controller.law.presets import SIM_DEFAULT
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.app import create_app
from server.auth.service import create_user
from server.sessions.store import STEPS
from server.settings import Settings
from tests.runtime.conftest import free_port
from tests.server.conftest import PASSWORD, SECRET, migrate
from tests.waiting import wait_for

pytestmark = pytest.mark.slow


@pytest.fixture
def rig_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def rig(rig_endpoint: str, tmp_path: Path) -> Iterator[RigNode]:
    with RigNode(
        "rig-e2e",
        simulated_rig("tremor"),
        params=SIM_DEFAULT.replace(a_h=0.03),
        # A test machine is not real-time: a long overrun streak must not fault the rig here.
        limits=RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0),
        listen=[rig_endpoint],
        journal_dir=tmp_path / "journal",
    ) as node:
        yield node


def server_app(database_url: str, rig_endpoint: str) -> FastAPI:
    settings = Settings(
        database_url=database_url, secret_key=SecretStr(SECRET), zenoh_connect=[rig_endpoint]
    )
    return create_app(settings, bridge=True)


def login(client: TestClient, username: str = "tina") -> None:
    r = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
    assert r.status_code == 200, r.text
    client.headers["X-CSRF-Token"] = r.json()["csrf_token"]


def prepare(database_url: str, *, admin: bool = False) -> None:
    """A migrated database with the therapist ``tina`` (and the admin ``admin``)."""
    migrate(database_url)
    app = create_app(
        Settings(database_url=database_url, secret_key=SecretStr(SECRET), zenoh_enabled=False),
        bridge=False,
    )
    with app.state.db.sessions() as db:
        create_user(db, "tina", PASSWORD, "therapist")
        if admin:
            create_user(db, "admin", PASSWORD, "admin")
        db.commit()
    app.state.db.engine.dispose()


def new_patient(client: TestClient) -> int:
    stages = client.get("/api/stages").json()
    r = client.post(
        "/api/patients",
        json={
            "code": "P-001",
            "name": "Ada Lovelace",
            "stage_id": stages[3]["id"],
            "affected_side": "left",
        },
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def ready(client: TestClient) -> int:
    """Sign in as the therapist, wait for the rig to be online, create a patient (its id)."""
    login(client)
    wait_for(lambda: [r for r in client.get("/api/rigs").json() if r["online"]])
    return new_patient(client)


def finished(client: TestClient, session_id: str) -> dict[str, Any] | None:
    body = client.get(f"/api/sessions/{session_id}").json()
    return body if body.get("metrics") is not None else None


def test_a_session_is_recorded_with_no_missing_samples(
    database_url: str, rig_endpoint: str, rig: RigNode
) -> None:
    prepare(database_url)
    app = server_app(database_url, rig_endpoint)
    with TestClient(app) as client:
        patient = ready(client)
        r = client.post(
            "/api/sessions",
            json={
                "patient_id": patient,
                "rig_id": "rig-e2e",
                "exercise": {"kind": "circle", "period": 6.0},
            },
        )
        assert r.status_code == 201, r.text
        session = r.json()
        assert session["state"] == "running" and session["first_seq"] is not None
        assert rig.core.params.a_h == pytest.approx(0.035)  # the patient's stage preset
        # A few seconds of the rig's own samples (counted, not timed: a loaded machine).
        wait_for(lambda: rig.core.seq - session["first_seq"] > 2600, timeout=60.0)
        stop = client.post(f"/api/sessions/{session['id']}/stop", json={"reason": "done"})
        assert stop.status_code == 200 and stop.json()["accepted"], stop.text
        body = wait_for(lambda: finished(client, session["id"]))
        assert body["state"] == "stopped"
        expected = body["last_seq"] - body["first_seq"] + 1
        assert body["samples_stored"] == expected > 2500
        assert body["metrics"]["missing_samples"] == 0
        # Metrics from stored samples agree with the controller's own record of the session.
        frames = rig.core.replay(body["first_seq"], body["last_seq"], session["id"])
        own = np.concatenate([f.samples for f in frames])
        assert own.size == expected
        for code, name in enumerate(("H-DR", "R-DR", "TS-SR", "SS-SR")):
            share = float(np.mean(own["region"] == code))
            assert body["metrics"]["time_fraction"][name] == pytest.approx(share, abs=1e-9)
        # To the storage's step: x and x_des are each stored within half a step per
        # coordinate, so each coordinate of x − x_des within one step, its norm within √2.
        assert body["metrics"]["max_error_m"] == pytest.approx(
            float(np.max(np.hypot(*(own["x"] - own["x_des"]).T))),
            rel=1e-5,
            abs=math.sqrt(2.0) * 2.0 ** STEPS["x"],
        )
        csv = client.get(f"/api/sessions/{session['id']}/export.csv")
        assert csv.status_code == 200 and len(csv.text.splitlines()) == expected + 1
        series = client.get(f"/api/sessions/{session['id']}/series?max_points=500").json()
        assert 0 < len(series["t"]) <= 500
        audit = client.get("/api/audit?entity=session").json()
        assert {"session_created", "session_started", "session_stopped"} <= {
            a["action"] for a in audit
        }


def test_a_server_restart_mid_session_loses_no_telemetry(
    database_url: str, rig_endpoint: str, rig: RigNode
) -> None:
    prepare(database_url)
    app = server_app(database_url, rig_endpoint)
    with TestClient(app) as client:
        patient = ready(client)
        r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
        session_id = r.json()["id"]
        first = r.json()["first_seq"]
        wait_for(lambda: rig.core.seq - first > 1500, timeout=60.0)
    app.state.db.engine.dispose()
    # The server is gone for 2000 of the rig's samples (about two seconds) while the rig
    # keeps recording.
    gone = rig.core.seq
    wait_for(lambda: rig.core.seq - gone > 2000, timeout=60.0)
    assert rig.core.state.value == "running"
    app2 = server_app(database_url, rig_endpoint)
    with TestClient(app2) as client:
        login(client)
        back = rig.core.seq
        wait_for(lambda: rig.core.seq - back > 1500, timeout=60.0)
        stop = client.post(f"/api/sessions/{session_id}/stop", json={})
        assert stop.status_code == 200, stop.text
        body = wait_for(lambda: finished(client, session_id), timeout=30.0)
        expected = body["last_seq"] - body["first_seq"] + 1
        assert body["samples_stored"] == expected > 4000
        assert body["metrics"]["missing_samples"] == 0
        assert body["gaps_filled"] > 1000  # the two seconds away came back by replay
        # Once the server confirmed every sample, the rig dropped its journal of the session.
        journal_dir = rig.core.journal_dir
        assert journal_dir is not None
        wait_for(lambda: not list(journal_dir.glob(f"*{session_id}*.rtj")))
    app2.state.db.engine.dispose()


def test_a_live_a_h_change_reaches_the_rig_and_the_live_stream_flows(
    database_url: str, rig_endpoint: str, rig: RigNode
) -> None:
    prepare(database_url)
    app = server_app(database_url, rig_endpoint)
    with TestClient(app) as client:
        patient = ready(client)
        session = client.post(
            "/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"}
        ).json()
        time.sleep(0.5)
        r = client.patch(f"/api/patients/{patient}", json={"a_h": 0.045, "reason": "doing well"})
        assert r.status_code == 200, r.text
        live = r.json()["live_config"]
        assert live["sent"] and live["accepted"], live
        assert rig.core.params.a_h == pytest.approx(0.045)
        audit = client.get(f"/api/audit?entity=patient&entity_id={patient}").json()
        change = next(a for a in audit if a["action"] == "parameter_changed")
        assert change["new"]["a_h"] == 0.045 and change["reason"] == "doing well"
        # An invalid change is refused by the API before it reaches the rig.
        bad = client.patch(f"/api/patients/{patient}", json={"a_h": 0.5, "reason": "test"})
        assert bad.status_code == 422 and "a_h" in bad.text
        assert rig.core.params.a_h == pytest.approx(0.045)
        # The live stream: server-sent events with the rig's decimated state. Opened three
        # seconds into the session, it starts with that history (a reloaded page's charts).
        first = rig.core.session_first_seq
        assert first is not None
        wait_for(lambda: rig.core.seq - first > 3000, timeout=30.0)
        with client.stream("GET", f"/api/sessions/{session['id']}/live") as stream:
            for line in stream.iter_lines():
                if line.startswith("data: "):
                    payload = json.loads(line[6:])
                    break
        assert payload["rig"] == "rig-e2e" and payload["state"] == "running"
        assert len(payload["seq"]) == len(payload["x"]) > 0
        seq = payload["seq"]
        assert seq[0] >= first and seq[-1] - seq[0] >= 2500, (first, seq[0], seq[-1])
        assert all(s % 20 == 0 for s in seq) and all(np.diff(seq) == 20)
        # ... and what is stored of the session so far, counted per region at the same rate.
        so_far = payload["so_far"]
        assert so_far["through_seq"] >= first and len(so_far["counts"]) == 4
        assert sum(so_far["counts"]) > 0.8 * (so_far["through_seq"] - first) / 20, so_far
        metrics = client.get("/metrics").text
        stored = [ln for ln in metrics.splitlines() if ln.startswith("rehab_ingest_samples_total")]
        assert stored and float(stored[0].split()[1]) > 0
        assert "rehab_rigs_online 1" in metrics
        estop = client.post(f"/api/sessions/{session['id']}/estop")  # no body needed
        assert estop.status_code == 200 and estop.json()["state"] == "estop"
        assert wait_for(lambda: rig.core.state.value == "estop")
        events = wait_for(
            lambda: [
                e
                for e in client.get(f"/api/sessions/{session['id']}").json()["events"]
                if e["kind"] == "emergency_stop"
            ]
        )
        assert events
        # Latched in the emergency stop, the rig refuses a new session's configuration: the
        # start answers why, the new session is cancelled (it never ran), and nothing of it
        # reaches the stopped session's record.
        wait_for(lambda: client.get(f"/api/sessions/{session['id']}").json()["state"] != "running")

        def applied() -> int:
            events = client.get(f"/api/sessions/{session['id']}").json()["events"]
            return sum(e["kind"] == "config_applied" for e in events)

        before = applied()
        refused = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
        assert refused.status_code == 409, refused.text
        assert "estop" in refused.json()["detail"] and "reset it first" in refused.json()["detail"]
        states = {s["id"]: s["state"] for s in client.get("/api/sessions").json()}
        assert sorted(states.values()) == ["aborted", "cancelled"], states
        time.sleep(1.0)  # the rig's events of the attempt, if any, have arrived
        assert applied() == before
