"""Past one server, on loopback with real Zenoh (explicit endpoints, multicast scouting off)
and a real database: ingest workers on two shards store disjoint rigs and together every
sample once; the API without the ingest starts a session on one replica and stops it on
another, while an ingest worker records it."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from pydantic import SecretStr
from sqlalchemy import select

from controller.protocol.transport import zenoh_config
from controller.runtime.node import RigNode
from server.app import create_app
from server.bridge.service import Bridge
from server.bridge.shard import Shard, shard_of
from server.db import Database
from server.ingest_bench import publish, seed_sessions, stored_ranges
from server.sessions.models import TherapySession
from server.settings import Settings
from tests.runtime.conftest import free_port
from tests.server import test_end_to_end
from tests.server.conftest import SECRET, migrate
from tests.server.test_end_to_end import finished, login, new_patient, prepare
from tests.server.test_ingest import _violations
from tests.waiting import wait_for

pytestmark = pytest.mark.slow
rig_endpoint = test_end_to_end.rig_endpoint  # fixtures: a simulated rig "rig-e2e" on Zenoh
rig = test_end_to_end.rig
RIGS = 8
SECONDS = 4.0  # of the publisher's 1 kHz samples per rig


def test_the_shard_of_a_rig_is_its_ids_crc32_and_every_rig_has_one() -> None:
    assert [shard_of(f"rig-{i}", 2) for i in range(1, 5)] == [1, 1, 1, 0]  # zlib.crc32
    rigs = [f"bench-{i:02d}" for i in range(200)]
    shards = [Shard.parse(f"{i}/3") for i in range(3)]
    assert all(sum(s.owns(r) for s in shards) == 1 for r in rigs)
    assert Shard.parse(rigs=["a", "b"]).owns("a") and not Shard.parse(rigs=["a"]).owns("b")
    for bad in ("2/2", "1/0", "x", "0/2/1"):
        with pytest.raises(ValueError):
            Shard.parse(bad)


@pytest.fixture
def router() -> Iterator[str]:
    """A Zenoh router on loopback (what the deployment's zenohd is): its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with zenoh.open(zenoh_config("router", listen=[endpoint])):
        yield endpoint


def _worker(url: str, endpoint: str, shard: Shard) -> Bridge:
    settings = Settings(
        database_url=url,
        secret_key=SecretStr(SECRET),
        zenoh_mode="client",
        zenoh_connect=[endpoint],
        rig_lost_grace_s=3600.0,  # the publisher's rigs send no status
    )
    return Bridge(settings, Database(url), shard=shard, peers=True).start()


def test_two_shards_store_disjoint_rigs_and_together_every_sample_once(
    database_url: str, router: str
) -> None:
    migrate(database_url)
    db = Database(database_url)
    sessions = seed_sessions(db, RIGS)
    workers = [_worker(database_url, router, Shard.parse(f"{i}/2")) for i in range(2)]
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    rigs = ctx.Process(target=publish, args=(router, sessions, SECONDS, ready, True))
    rigs.start()
    try:
        assert ready.wait(120)
        rigs.join(120)
        expected = int(SECONDS / 0.05) * 50
        wait_for(
            lambda: (
                all(n == expected for _, n, _, _ in stored_ranges(db).values())
                and len(stored_ranges(db)) == RIGS
            ),
            timeout=120.0,
            why=lambda: f"stored {stored_ranges(db)}",
        )
    finally:
        if rigs.is_alive():
            rigs.terminate()
        for w in workers:
            w.stop()
    followed = [w.bus.followed for w in workers]
    every = {rig_id for rig_id, _ in sessions}
    assert followed[0].isdisjoint(followed[1]) and followed[0] | followed[1] == every
    for i, mine in enumerate(followed):
        assert mine and all(shard_of(r, 2) == i for r in mine)
        assert set(workers[i].live) == mine  # nothing of the other shard's rigs arrived
    stored = stored_ranges(db)
    for _, sid in sessions:
        _, n, lo, hi = stored[sid]
        assert (n, lo, hi) == (expected, 0, expected - 1), sid  # contiguous, nothing twice
    assert sum(w.counters.samples_stored for w in workers) == RIGS * expected
    with db.sessions() as s:
        rows = s.scalars(select(TherapySession)).all()
        assert {r.samples_stored for r in rows} == {expected}
    db.engine.dispose()
    for w in workers:
        w.db.engine.dispose()


def _api(url: str, endpoint: str) -> Any:
    settings = Settings(
        database_url=url, secret_key=SecretStr(SECRET), zenoh_connect=[endpoint], ingest=False
    )
    return create_app(settings, bridge=True)


def test_a_session_started_on_one_api_replica_is_stopped_on_another(
    database_url: str, rig_endpoint: str, rig: RigNode
) -> None:
    node, endpoint = rig, rig_endpoint
    prepare(database_url)
    ingest = _worker(database_url, endpoint, Shard.parse(rigs=["rig-e2e"]))
    refused = [_violations("rig-e2e", k) for k in ("config-unknown-request", "unknown-ack")]
    one, two = _api(database_url, endpoint), _api(database_url, endpoint)
    try:
        with TestClient(one) as a, TestClient(two) as b:
            login(a)
            login(b)
            wait_for(lambda: [r for r in b.get("/api/rigs").json() if r["online"]], timeout=60)
            patient = new_patient(a)
            r = a.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-e2e"})
            assert r.status_code == 201, r.text
            session = r.json()
            assert session["state"] == "running"
            first = session["first_seq"]
            wait_for(lambda: node.core.seq - first > 1500, timeout=60.0)
            # A live change through the second replica: the ingest takes the rig's answer
            # as the answer to that replica's request (server.bridge.requests).
            change = b.patch(f"/api/patients/{patient}", json={"a_h": 0.045, "reason": "better"})
            assert change.json()["live_config"]["accepted"], change.text
            wait_for(lambda: node.core.seq - first > 3000, timeout=60.0)
            stop = b.post(f"/api/sessions/{session['id']}/stop", json={"reason": "done"})
            assert stop.status_code == 200 and stop.json()["accepted"], stop.text
            body = wait_for(lambda: finished(a, session["id"]), timeout=60.0)
            assert body["state"] == "stopped"
            assert body["samples_stored"] == body["last_seq"] - body["first_seq"] + 1 > 2500
            assert body["metrics"]["missing_samples"] == 0
            changes = body["param_changes"]
            assert [c["a_h"] for c in changes] == [pytest.approx(0.045)], changes
            assert changes[0]["reason"] == "better" and changes[0]["user"] == "tina"
            # The replicas stored nothing themselves: every sample is the ingest's.
            assert one.state.bridge.counters.samples_stored == 0
            assert two.state.bridge.counters.samples_stored == 0
            assert ingest.counters.samples_stored >= body["samples_stored"]
            kinds = ("config-unknown-request", "unknown-ack")
            assert [_violations("rig-e2e", k) for k in kinds] == refused
    finally:
        ingest.stop()
        ingest.db.engine.dispose()
        one.state.db.engine.dispose()
        two.state.db.engine.dispose()


def test_the_commands_take_a_shard_and_refuse_one_that_is_not(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from server.cli import build_parser, main

    assert build_parser().parse_args(["server", "--no-ingest"]).no_ingest
    assert main(["ingest", "--shard", "2/2"]) == 2
    assert "I must be 0 … N-1" in capsys.readouterr().err
    assert main(["ingest", "--shard", "0/2", "--rigs", "a"]) == 2
    assert "not both" in capsys.readouterr().err
