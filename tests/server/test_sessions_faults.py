"""Sessions always end, and say why, on the real chain (a simulated rig's controller on
Zenoh loopback, the server's bridge and API): the rig stops while the server is away, the
controller dies and comes back, the database refuses writes for a while, the rig's replays
are slow, the rig no longer holds what is missing. No sample the rig still holds is lost,
what it no longer holds is counted and audited, and every end is audited."""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.law.presets import SIM_DEFAULT
from controller.protocol import telemetry as tm
from controller.runtime import link
from controller.runtime.frames import FrameRing
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.bridge.ingest import SessionTrack
from tests.runtime.conftest import free_port
from tests.server.test_end_to_end import finished, login, prepare, ready, server_app
from tests.waiting import wait_for

pytestmark = pytest.mark.slow


def _node(endpoint: str, journal: Path | None, **limits: Any) -> RigNode:
    return RigNode(
        "rig-e2e",
        simulated_rig("tremor"),
        params=SIM_DEFAULT.replace(a_h=0.03),
        limits=RuntimeLimits(overrun_streak=100_000, watchdog_s=5.0, **limits),
        listen=[endpoint],
        journal_dir=journal,
    )


@pytest.fixture
def rig_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def short_grace_rig(rig_endpoint: str, tmp_path: Path) -> Iterator[RigNode]:
    with _node(rig_endpoint, tmp_path / "journal", link_grace_s=1.0) as node:
        yield node


def _audit(client: TestClient, session_id: str) -> list[str]:
    rows = client.get(f"/api/audit?entity=session&entity_id={session_id}").json()
    return [a["action"] for a in rows]


def test_a_rig_that_stopped_while_the_server_was_away_ends_the_session_with_its_reason(
    database_url: str, rig_endpoint: str, short_grace_rig: RigNode
) -> None:
    rig = short_grace_rig
    # Away for longer than the rig's link grace: the rig stops on its own, and its event
    # about it goes nowhere; it keeps recording idle samples into the open session.
    session_id = _away_until_stopped(database_url, rig_endpoint, rig, 1000)
    assert "lost link" in rig.core.stop_reason
    app2 = server_app(database_url, rig_endpoint)
    with TestClient(app2) as client:
        login(client, "admin")
        body = wait_for(lambda: finished(client, session_id), timeout=40.0)
        assert body["state"] == "aborted" and "lost link" in body["reason"], body
        frames = rig.core.replay(body["first_seq"], body["last_seq"], session_id)
        own = np.concatenate([f.samples for f in frames])
        # Storage ends at the first stopped sample: no idle samples of the stopped rig.
        stopped = np.flatnonzero(own["flags"] & 8)
        assert stopped.size == 1 and own["seq"][stopped[0]] == body["last_seq"]
        assert body["samples_stored"] == body["last_seq"] - body["first_seq"] + 1 == own.size
        assert body["metrics"]["missing_samples"] == 0
        assert "session_aborted" in _audit(client, session_id)
    app2.state.db.engine.dispose()


def test_a_controller_that_dies_mid_session_and_comes_back_ends_it_from_its_journal(
    database_url: str, rig_endpoint: str, tmp_path: Path
) -> None:
    prepare(database_url, admin=True)
    journal = tmp_path / "journal"
    app = server_app(database_url, rig_endpoint)
    with TestClient(app) as client:
        with _node(rig_endpoint, journal):
            patient = ready(client)
            r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
            assert r.status_code == 201, r.text
            session_id = r.json()["id"]
            time.sleep(1.5)
            # The process ends here with the session open (as after a crash): nobody
            # stops the session; what it recorded is in its journal.
        held = list(journal.glob(f"*{session_id}*.rtj"))
        assert held
        time.sleep(0.5)
        with _node(rig_endpoint, journal) as again:
            assert session_id in again.reloaded
            last = again.reloaded[session_id].last_seq
            login(client, "admin")
            body = wait_for(lambda: finished(client, session_id), timeout=40.0)
            assert body["state"] == "aborted" and "restart" in body["reason"], body
            assert body["last_seq"] == last
            assert body["samples_stored"] == body["last_seq"] - body["first_seq"] + 1
            assert body["metrics"]["missing_samples"] == 0
            assert "session_aborted" in _audit(client, session_id)
            wait_for(lambda: not held[0].exists(), timeout=20.0)  # stored: journal dropped
    app.state.db.engine.dispose()


def test_a_database_that_refuses_writes_loses_nothing_and_says_so(
    database_url: str, rig_endpoint: str, tmp_path: Path
) -> None:
    if not database_url.startswith("sqlite"):
        pytest.skip("the write lock of another process is a SQLite fault (PostgreSQL: faults.py)")
    prepare(database_url, admin=True)
    app = server_app(database_url, rig_endpoint)
    with _node(rig_endpoint, tmp_path / "journal") as rig, TestClient(app) as client:
        patient = ready(client)
        r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
        session_id = r.json()["id"]
        time.sleep(1.0)
        lock = sqlite3.connect(database_url.split("///", 1)[1], isolation_level=None)
        lock.execute("BEGIN IMMEDIATE")  # another process holds the write lock
        try:
            assert wait_for(lambda: client.get("/readyz").status_code == 503, timeout=30.0)
            assert "writes failing" in client.get("/readyz").text
            stored_before = rig.core.counters.frames_sent
            time.sleep(2.0)
            assert rig.core.counters.frames_sent > stored_before  # the rig goes on
        finally:
            lock.execute("ROLLBACK")
            lock.close()
        wait_for(lambda: client.get("/readyz").status_code == 200, timeout=30.0)
        login(client, "admin")
        stop = client.post(f"/api/sessions/{session_id}/stop")
        assert stop.status_code == 200, stop.text
        body = wait_for(lambda: finished(client, session_id), timeout=40.0)
        assert body["state"] == "stopped"
        assert body["samples_stored"] == body["last_seq"] - body["first_seq"] + 1
        assert body["metrics"]["missing_samples"] == 0
        metrics = client.get("/metrics").text
        failures = [
            ln for ln in metrics.splitlines() if ln.startswith("rehab_storage_write_failures")
        ]
        assert failures and any(float(ln.split()[-1]) > 0 for ln in failures)
    app.state.db.engine.dispose()


def _away_until_stopped(
    database_url: str, rig_endpoint: str, rig: RigNode, away_samples: int
) -> str:
    """Start a session, stop the server with it running; the rig stops on its own (its link
    grace) and records ``away_samples`` more before this returns. The session's id."""
    prepare(database_url, admin=True)
    app = server_app(database_url, rig_endpoint)
    with TestClient(app) as client:
        patient = ready(client)
        r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
        assert r.status_code == 201, r.text
        session_id: str = r.json()["id"]
        time.sleep(1.0)
    app.state.db.engine.dispose()
    gone_at = rig.core.seq
    wait_for(lambda: rig.core.state.value == "stopped", timeout=30.0)
    wait_for(lambda: rig.core.seq >= gone_at + away_samples, timeout=60.0)
    return session_id


def test_slow_replays_after_an_outage_are_asked_again_until_nothing_is_missing(
    database_url: str, rig_endpoint: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A loaded rig: its replay thread sends 300 samples/s, so fetching the outage (6 s, the
    # rig's stop 3 s into it) takes longer than one replay query waits, and queries time
    # out or find the rig busy for longer than the 15 s after which the server used to give
    # up.
    monkeypatch.setattr(link, "REPLAY_RATE", 300.0)
    with _node(rig_endpoint, tmp_path / "journal", link_grace_s=3.0) as rig:
        session_id = _away_until_stopped(database_url, rig_endpoint, rig, 6000)
        app = server_app(database_url, rig_endpoint)
        with TestClient(app) as client:
            login(client, "admin")
            body = wait_for(lambda: finished(client, session_id), timeout=150.0)
            bridge = app.state.bridge
            assert body["state"] == "aborted" and "lost link" in body["reason"], body
            own = np.concatenate(
                [
                    f.samples
                    for f in rig.core.replay(body["first_seq"], body["last_seq"], session_id)
                ]
            )
            stopped = np.flatnonzero(own["flags"] & 8)
            assert own["seq"][stopped[0]] == body["last_seq"]  # the rig's own first stop
            assert body["samples_stored"] == body["last_seq"] - body["first_seq"] + 1
            assert body["metrics"]["missing_samples"] == 0
            assert body["metrics"]["gaps_filled"] > 0  # the outage came back by replay
            assert bridge.counters.replay_failures > 0  # the rig was too slow for a query
            assert "session_incomplete" not in _audit(client, session_id)
        app.state.db.engine.dispose()


def test_what_the_rig_no_longer_holds_is_counted_missing_and_audited(
    database_url: str, rig_endpoint: str
) -> None:
    # No journal and a ring of 40 frames (2 s): after 6 s away, the start of the outage is
    # gone from the rig. Its complete answer says so: the session is finalised at once
    # (not after the rig's absence limit) with the loss in missing_samples and the audit.
    node = _node(rig_endpoint, None, link_grace_s=1.0)
    node.core.ring = FrameRing(40)
    with node as rig:
        session_id = _away_until_stopped(database_url, rig_endpoint, rig, 6000)
        app = server_app(database_url, rig_endpoint)
        with TestClient(app) as client:
            login(client, "admin")
            body = wait_for(lambda: finished(client, session_id), timeout=60.0)
            span = body["last_seq"] - body["first_seq"] + 1
            missing = body["metrics"]["missing_samples"]
            assert missing > 0 and body["samples_stored"] == span - missing, body
            rows = client.get(f"/api/audit?entity=session&entity_id={session_id}").json()
            loss = [a for a in rows if a["action"] == "session_incomplete"]
            assert len(loss) == 1, [a["action"] for a in rows]
            assert loss[0]["new"]["missing_samples"] == missing
            assert "no longer holds" in loss[0]["reason"]
        app.state.db.engine.dispose()


@settings(max_examples=60, deadline=None)
@given(
    received=st.lists(st.integers(0, 400), min_size=1, max_size=300),
    written=st.integers(0, 10),
    gone=st.lists(st.tuples(st.integers(0, 400), st.integers(0, 40)), max_size=4),
)
def test_a_partial_write_keeps_the_rest_pending_and_gone_ranges_are_not_wanted(
    received: list[int], written: int, gone: list[tuple[int, int]]
) -> None:
    """Writing only the first chunks (a transaction's limit) loses nothing: every sample
    received is stored or still pending; what the rig no longer holds is not asked for,
    but is still missing."""
    track = SessionTrack("s", "r", first_seq=0)
    samples = np.zeros(len(received), dtype=tm.SAMPLE_DTYPE)
    samples["seq"] = received
    track.add(samples)
    chunks = track.peek_chunks(17)
    track.commit(chunks[:written])
    stored = {s for a, b in track.stored for s in range(a, b + 1)}
    pending = {int(s) for p in track.pending for s in p["seq"]}
    assert stored | pending == set(received) and not stored & pending
    track.mark_gone([(a, a + n) for a, n in gone])
    missing = {s for a, b in track.missing(settle=0) for s in range(a, b + 1)}
    wanted = {s for a, b in track.wanted(settle=0) for s in range(a, b + 1)}
    held_gone = {s for a, b in track.gone for s in range(a, b + 1)}
    assert wanted == missing - held_gone and not held_gone - set(range(track.max_seen + 1))
