"""A whole stack on loopback for the 3D view's tests and benchmarks: simulated rigs streaming
over real Zenoh, the server (bridge, API, viewer) under uvicorn on a free port, a real
SQLite file, and the users of ``tests.server.conftest`` (tina therapist, eddie engineer)."""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI
from pydantic import SecretStr

from controller.law.presets import SIM_DEFAULT
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.app import create_app
from server.auth.service import create_user
from server.settings import Settings
from tests.runtime.conftest import free_port
from tests.server.conftest import PASSWORD, SECRET, USERS, migrate
from tests.waiting import wait_for


@dataclass
class Stack:
    app: FastAPI
    url: str
    rigs: dict[str, RigNode]
    server: uvicorn.Server
    cookies: dict[str, dict[str, str]] = field(default_factory=dict)

    @contextmanager
    def sign_in(self, username: str) -> Iterator[httpx.Client]:
        """An HTTP client signed in as ``username`` (cookies and CSRF header set)."""
        with httpx.Client(base_url=self.url, timeout=10.0) as client:
            r = client.post("/api/auth/login", json={"username": username, "password": PASSWORD})
            assert r.status_code == 200, r.text
            client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
            yield client

    def start_session(
        self, client: httpx.Client, code: str, name: str, stage: int = 3, rig: str = "rig-v"
    ) -> str:
        """Create a patient (``code``, ``name``, the ``stage``-th recovery stage) and start a
        circle session of theirs on ``rig``; the session's id."""
        stages = client.get("/api/stages").json()
        r = client.post(
            "/api/patients",
            json={
                "code": code,
                "name": name,
                "stage_id": stages[stage]["id"],
                "affected_side": "left",
            },
        )
        assert r.status_code == 201, r.text
        r = client.post(
            "/api/sessions",
            json={"patient_id": r.json()["id"], "rig_id": rig, "exercise": {"kind": "circle"}},
        )
        assert r.status_code == 201, r.text
        session: str = r.json()["id"]
        return session

    def cookie_header(self, username: str) -> str:
        with self.sign_in(username) as client:
            return "; ".join(f"{k}={v}" for k, v in client.cookies.items())


def prepare_database(database_url: str) -> None:
    """Migrate ``database_url`` and create the test users."""
    migrate(database_url)
    app = create_app(
        Settings(database_url=database_url, secret_key=SecretStr(SECRET), zenoh_enabled=False),
        bridge=False,
    )
    with app.state.db.sessions() as db:
        for username, role in USERS:
            create_user(db, username, PASSWORD, role, full_name=username.title())
        db.commit()
    app.state.db.engine.dispose()


def serve(app: FastAPI, timeout_s: float = 60.0) -> tuple[uvicorn.Server, threading.Thread, str]:
    """``app`` under uvicorn on a free loopback port (in a thread), once it serves: the
    server (``should_exit = True`` runs the app's shutdown), its thread and its URL."""
    port = free_port()
    config = uvicorn.Config(
        app, host="127.0.0.1", port=port, log_level="warning", ws="websockets-sansio"
    )
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, daemon=True, name="uvicorn")
    thread.start()
    wait_for(lambda: server.started or not thread.is_alive(), timeout_s)
    if not server.started:
        raise RuntimeError("the server did not start")
    return server, thread, f"http://127.0.0.1:{port}"


@contextmanager
def stack(
    tmp: Path, rig_ids: Sequence[str] = ("rig-v",), patient: str = "tremor", **settings: Any
) -> Iterator[Stack]:
    """Rigs ``rig_ids`` (each listening on its own loopback port) and the server connected to
    all of them, serving on ``Stack.url``; everything stopped on exit."""
    database_url = f"sqlite:///{tmp / 'viewer.db'}"
    prepare_database(database_url)
    endpoints = {rig: f"tcp/127.0.0.1:{free_port()}" for rig in rig_ids}
    nodes: dict[str, RigNode] = {}
    try:
        for k, (rig, endpoint) in enumerate(endpoints.items()):
            nodes[rig] = RigNode(
                rig,
                simulated_rig(patient, seed=k),
                params=SIM_DEFAULT.replace(a_h=0.03),
                limits=RuntimeLimits(overrun_streak=100_000, watchdog_s=30.0),  # not real-time
                listen=[endpoint],
                journal_dir=tmp / f"journal-{rig}",
            ).start()
        app = create_app(
            Settings(
                database_url=database_url,
                secret_key=SecretStr(SECRET),
                zenoh_connect=list(endpoints.values()),
                **settings,
            ),
            bridge=True,
        )
        server, thread, url = serve(app)
        s = Stack(app=app, url=url, rigs=nodes, server=server)
        with s.sign_in("tina") as client:
            wait_for(
                lambda: (
                    {r["id"] for r in client.get("/api/rigs").json() if r["online"]} >= set(rig_ids)
                ),
                30.0,
                0.2,
            )
        try:
            yield s
        finally:
            server.should_exit = True  # the app's shutdown stops the viewers (and the bridge)
            thread.join(timeout=10.0)
            app.state.db.engine.dispose()
    finally:
        for node in nodes.values():
            node.stop()
