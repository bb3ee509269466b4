"""A normal session over mutual TLS with the access-control lists: the rig's controller
listening on TLS, the server's bridge joining it with its own certificate — every sample
recorded."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import SecretStr

from controller.law.presets import SIM_DEFAULT
from controller.protocol.pki import Pki
from controller.protocol.transport import require_identity
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.app import create_app
from server.settings import Settings
from tests.runtime.conftest import free_port
from tests.server.conftest import SECRET
from tests.server.test_end_to_end import finished, prepare, ready
from tests.waiting import wait_for

pytestmark = pytest.mark.slow


@pytest.fixture
def rig_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def tls_rig(pki: Pki, rig_id: str, endpoint: str, journal: Path) -> RigNode:
    identity, acl_rigs = require_identity(pki.root, rig_id, demo=False)
    return RigNode(
        rig_id,
        simulated_rig("tremor"),
        params=SIM_DEFAULT.replace(a_h=0.03),
        limits=RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0),  # not real-time
        listen=[endpoint],
        journal_dir=journal,
        identity=identity,
        acl_rigs=acl_rigs,
    )


@pytest.fixture
def rig(pki: Pki, rig_endpoint: str, tmp_path: Path) -> Iterator[RigNode]:
    with tls_rig(pki, "rig-A", rig_endpoint, tmp_path / "journal") as node:
        yield node


def tls_server(database_url: str, pki: Pki, rig_endpoint: str) -> FastAPI:
    settings = Settings(
        database_url=database_url,
        secret_key=SecretStr(SECRET),
        zenoh_connect=[rig_endpoint],
        pki_dir=str(pki.root),
    )
    return create_app(settings, bridge=True)


def test_a_session_over_tls_with_acl_records_every_sample(
    database_url: str, pki: Pki, rig_endpoint: str, rig: RigNode
) -> None:
    prepare(database_url)
    app = tls_server(database_url, pki, rig_endpoint)
    with TestClient(app) as client:
        patient = ready(client)
        r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-A"})
        assert r.status_code == 201, r.text
        session = r.json()
        assert session["state"] == "running"
        time.sleep(3.0)
        stop = client.post(f"/api/sessions/{session['id']}/stop", json={"reason": "done"})
        assert stop.status_code == 200 and stop.json()["accepted"], stop.text
        body = wait_for(lambda: finished(client, session["id"]))
        expected = body["last_seq"] - body["first_seq"] + 1
        assert body["samples_stored"] == expected > 2500
        assert body["metrics"]["missing_samples"] == 0
    app.state.db.engine.dispose()


def test_a_plain_tcp_server_cannot_reach_a_tls_rig(
    database_url: str, rig_endpoint: str, rig: RigNode
) -> None:
    prepare(database_url)
    settings = Settings(
        database_url=database_url, secret_key=SecretStr(SECRET), zenoh_connect=[rig_endpoint]
    )
    app = create_app(settings, bridge=True)
    with TestClient(app) as client:
        time.sleep(2.0)
        assert client.app.state.bridge.session.info.peers_zid() == []  # type: ignore[attr-defined]
    app.state.db.engine.dispose()
