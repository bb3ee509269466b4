"""A whole session through the API on the hardware path: the HIL bench's simulated CiA 402
drives and Net F/T under the real runtime, streaming over Zenoh into the server, which
stores it like any other; the torques the drives applied are the law's, to their
quantisation; a drive's EMCY mid-session stops it with the drive's code in the record."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from controller.hardware.run import HardwareSetup
from controller.runtime.node import RigNode
from tests.hardware.conftest import hil_node
from tests.runtime.conftest import free_port
from tests.server.test_end_to_end import finished, login, new_patient, prepare, server_app
from tests.waiting import wait_for

pytestmark = pytest.mark.slow


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def hardware(
    bench: Callable[..., HardwareSetup], endpoint: str, tmp_path: Path
) -> Iterator[tuple[HardwareSetup, RigNode]]:
    setup = bench(patient="tremor")
    with hil_node(setup, endpoint=endpoint, journal=tmp_path / "journal") as node:
        yield setup, node


def start_session(client: TestClient) -> dict[str, Any]:
    login(client)
    wait_for(lambda: [r for r in client.get("/api/rigs").json() if r["online"]], timeout=60.0)
    patient = new_patient(client)
    r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-2"})
    assert r.status_code == 201, r.text
    session = r.json()
    assert session["state"] == "running", session
    return dict(session)


def aligned(law: np.ndarray, applied: np.ndarray) -> int:
    """Where the law's torque series sits in the drive's (the drive applied every SYNC since
    power-on; the session is a stretch of it): the offset with the smallest difference."""
    best, where = np.inf, -1
    for k in range(applied.size - law.size + 1):
        d = float(np.max(np.abs(applied[k : k + law.size] - law)))
        if d < best:
            best, where = d, k
    return where


def test_a_session_on_the_hil_bench_is_stored_whole_with_the_laws_torques(
    database_url: str, endpoint: str, hardware: tuple[HardwareSetup, RigNode]
) -> None:
    setup, node = hardware
    assert setup.bench is not None
    prepare(database_url)
    app = server_app(database_url, endpoint)
    with TestClient(app) as client:
        session = start_session(client)
        wait_for(lambda: node.core.seq - session["first_seq"] > 3000, timeout=120.0)
        assert node.core.running, node.core.stop_reason
        stop = client.post(f"/api/sessions/{session['id']}/stop", json={"reason": "done"})
        assert stop.status_code == 200 and stop.json()["accepted"], stop.text
        body = wait_for(lambda: finished(client, session["id"]), timeout=60.0)
        assert body["state"] == "stopped"
        expected = body["last_seq"] - body["first_seq"] + 1
        assert body["samples_stored"] == expected > 3000
        assert body["metrics"]["missing_samples"] == 0
        assert body["metrics"]["rms_error_m"] < 0.05  # the hand followed the exercise
    app.state.db.engine.dispose()
    frames = node.core.replay(body["first_seq"], body["last_seq"], session["id"])
    own = np.concatenate([f.samples for f in frames])
    tau = own["tau"].astype(float)  # what the law commanded (after the runtime's clip)
    assert np.max(np.abs(tau)) > 0.5  # the law did push
    for j, drive in enumerate(setup.bench.drives):
        lsb = drive.axis.torque_lsb
        applied = np.asarray(drive.received, dtype=float) * lsb * drive.axis.direction
        k = aligned(tau[:, j], applied)
        stretch = applied[k : k + tau.shape[0]]
        assert stretch.size == tau.shape[0]
        # every tick's torque reached the drive, equal to the law's within half a step of
        # its quantisation (1 ‰ of rated torque), plus the record's float32 rounding
        assert np.max(np.abs(stretch - tau[:, j])) <= lsb / 2 + 1e-4


def test_an_emcy_mid_session_stops_it_with_the_drives_code_in_the_record(
    database_url: str, endpoint: str, hardware: tuple[HardwareSetup, RigNode]
) -> None:
    setup, node = hardware
    twin = setup.bench
    assert twin is not None
    prepare(database_url)
    app = server_app(database_url, endpoint)
    with TestClient(app) as client:
        session = start_session(client)
        wait_for(lambda: node.core.seq - session["first_seq"] > 1000, timeout=120.0)
        assert node.core.running, node.core.stop_reason  # canary: the session runs
        twin.drives[1].fault(0x2310)  # the elbow drive: continuous over-current
        wait_for(lambda: not node.core.running, timeout=30.0)
        assert setup.driver.fault_code == 0x2310
        assert "0x2310 continuous over-current" in node.core.stop_reason

        def recorded() -> Any:
            events = client.get(f"/api/sessions/{session['id']}").json().get("events", [])
            return [e for e in events if e["kind"] == "fault" and "0x2310" in e["detail"]]

        fault = wait_for(recorded, timeout=30.0)[0]
        assert "drive 2 (elbow): EMCY 0x2310 continuous over-current" in fault["detail"]
        assert fault["snapshot"]["device_code"] == 0x2310  # the code as data, not only words
        # the therapist's Reset: a fault reset on the drive, power on, the rig active again
        r = client.post("/api/rigs/rig-2/reset", json={"reason": "checked the elbow"})
        assert r.status_code == 200, r.text
        wait_for(lambda: setup.driver.state.value == "active" and node.core.state.value == "idle")
        wait_for(lambda: twin.drives[1].state == "OPERATION ENABLED")
    app.state.db.engine.dispose()
