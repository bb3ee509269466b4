"""``rehab demo``: the whole product on one machine, with embedded defaults.

A simulated rig's controller (a separate process, Zenoh on loopback), the session server on
a SQLite file under ``var/``, demo users and patients. With ``--duration`` it also drives
one session through the API as a therapist would, prints its metrics and exits.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr

DEMO_USERS = (
    ("therapist", "therapist", "Theo Therapist"),
    ("engineer", "engineer", "Erin Engineer"),
    ("admin", "admin", "Ada Admin"),
)
DEMO_PASSWORD = "rehab-demo-password"
DEMO_PATIENTS = (
    ("P-001", "Alex Morgan", "S1", "right", "ischaemic stroke, 3 weeks"),
    ("P-002", "Sam Rivera", "S3", "left", "haemorrhagic stroke, 4 months"),
    ("P-003", "Jo Chen", "S5", "right", "ischaemic stroke, 9 months"),
)


def seed(database_url: str) -> None:
    """Demo users and patients (idempotent)."""
    from sqlalchemy import select

    from server.auth.models import User
    from server.auth.service import create_user
    from server.bootstrap import ensure_reference_data
    from server.db import Database
    from server.patients.models import Patient
    from server.stages.models import Stage

    db = Database(database_url)
    ensure_reference_data(db)
    with db.sessions() as session:
        for username, role, name in DEMO_USERS:
            if session.scalar(select(User).where(User.username == username)) is None:
                create_user(session, username, DEMO_PASSWORD, role, full_name=name)
        stages = {s.code: s.id for s in session.scalars(select(Stage))}
        for code, name, stage, side, diagnosis in DEMO_PATIENTS:
            if session.scalar(select(Patient).where(Patient.code == code)) is None:
                session.add(
                    Patient(
                        code=code,
                        name=name,
                        stage_id=stages[stage],
                        affected_side=side,
                        diagnosis=diagnosis,
                    )
                )
        session.commit()
    db.engine.dispose()


def _wait(url: str, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not answer within {timeout:g} s")


def drive_session(base: str, rig: str, seconds: float) -> dict[str, Any]:
    """Sign in as the demo therapist, run one session on ``rig`` and return it, finished."""
    with httpx.Client(base_url=base, timeout=10.0) as client:
        r = client.post(
            "/api/auth/login", json={"username": "therapist", "password": DEMO_PASSWORD}
        )
        r.raise_for_status()
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        end = time.monotonic() + 15.0
        while time.monotonic() < end:
            if any(x["id"] == rig and x["online"] for x in client.get("/api/rigs").json()):
                break
            time.sleep(0.3)
        patient = client.get("/api/patients", params={"q": "P-002"}).json()[0]
        r = client.post(
            "/api/sessions",
            json={
                "patient_id": patient["id"],
                "rig_id": rig,
                "exercise": {"kind": "circle", "period": 8.0},
            },
        )
        if r.status_code != 201:
            raise RuntimeError(f"could not start a session: {r.status_code} {r.text}")
        session = r.json()
        time.sleep(seconds)
        client.post(f"/api/sessions/{session['id']}/stop", json={"reason": "demo finished"})
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            body: dict[str, Any] = client.get(f"/api/sessions/{session['id']}").json()
            if body.get("metrics") is not None:
                return body
            time.sleep(0.3)
    raise RuntimeError("the session's metrics did not arrive in time")


def run(
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    rig_port: int = 7447,
    duration: float | None = None,
    var: Path = Path("var"),
) -> int:
    """Start the controller and the server; serve until Ctrl-C (or drive one session)."""
    import uvicorn

    from server.app import create_app
    from server.migrate import upgrade
    from server.settings import DEMO_SECRET, Settings

    var.mkdir(parents=True, exist_ok=True)
    database_url = f"sqlite:///{(var / 'demo.db').resolve()}"
    upgrade(database_url)
    seed(database_url)
    endpoint = f"tcp/127.0.0.1:{rig_port}"
    controller = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.cli",
            "controller",
            "--sim",
            "--rig",
            "rig-1",
            "--listen",
            endpoint,
            "--patient",
            "tremor",
            "--journal",
            str(var / "journal"),
            "--overrun-streak",  # the demo shares a desktop machine: tolerate hiccups
            "200",
        ],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    settings = Settings(
        database_url=database_url,
        demo=True,
        secret_key=SecretStr(DEMO_SECRET),
        zenoh_connect=[endpoint],
        host=host,
        port=port,
    )
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://{host}:{port}"
    try:
        _wait(f"{base}/healthz")
        print(f"\nrehab demo is running: {base}/docs (API), simulated rig 'rig-1' on {endpoint}")
        print(f"  sign in as therapist / engineer / admin, password: {DEMO_PASSWORD}")
        print(f"  data: {database_url} (demo mode: not for patient data)\n", flush=True)
        if duration is not None:
            body = drive_session(base, "rig-1", duration)
            m = body["metrics"]
            tf = "  ".join(f"{k} {v * 100:.1f}%" for k, v in m["time_fraction"].items())
            print(f"session {body['id']} on rig-1 for {body['patient_code']}: {body['state']}")
            print(
                f"  {body['samples_stored']} samples stored, {m['missing_samples']} missing; {tf}"
            )
            print(
                f"  RMS error {m['rms_error_m'] * 100:.2f} cm, "
                f"max {m['max_error_m'] * 100:.2f} cm, "
                f"patient work {m['work_patient_J']:.2f} J, SPARC {m['smoothness_sparc']}"
            )
            return 0 if m["missing_samples"] == 0 else 1
        while thread.is_alive():
            thread.join(0.5)
        return 0
    except KeyboardInterrupt:
        print("\nrehab demo: stopped", flush=True)
        return 0
    except RuntimeError as exc:
        print(f"rehab demo: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        server.should_exit = True
        thread.join(timeout=10.0)
        controller.terminate()
        try:
            controller.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            controller.kill()
