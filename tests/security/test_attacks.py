"""The attacks of the bus-security issue, repeated on a clinic bus (a router on mutual TLS
with the generated ACL, the rig's controller and the server joining it as clients): an
insider with another rig's certificate tries each one during a patient's session, and
each fails with the session's data intact."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from fastapi.testclient import TestClient
from pydantic import SecretStr

from controller.law.presets import SIM_DEFAULT
from controller.protocol import (
    SERVER_ALIVE,
    Command,
    ConfigRequest,
    Event,
    RegionParams,
    RigKeys,
    TelemetryFrame,
    encode,
)
from controller.protocol.messages import CommandKind
from controller.protocol.pki import Pki
from controller.protocol.telemetry import SAMPLE_DTYPE
from controller.protocol.transport import require_identity, zenoh_config
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.app import create_app
from server.settings import Settings
from tests.runtime.conftest import free_port
from tests.security.conftest import plain_config
from tests.server.conftest import SECRET
from tests.server.test_end_to_end import finished, prepare, ready
from tests.waiting import wait_for

pytestmark = pytest.mark.slow
A = RigKeys("rig-A")


@dataclass
class Clinic:
    router: zenoh.Session
    endpoint: str
    rig: RigNode
    attacker: zenoh.Session  # holds rig-B's certificate
    client: TestClient
    session_id: str
    patient: int
    killed: bool = False

    def kill(self) -> None:
        """The controller dies mid-session (its loop and bus session end; nobody ends the
        session)."""
        self.killed = True
        self.rig.stop()


def _client_config(pki: Pki, name: str, endpoint: str) -> zenoh.Config:
    identity, rigs = require_identity(pki.root, name, demo=False)
    return zenoh_config("client", connect=[endpoint], identity=identity, rigs=rigs)


@pytest.fixture
def clinic(database_url: str, pki: Pki, tmp_path: Path) -> Iterator[Clinic]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    router_id, rigs = require_identity(pki.root, "router", demo=False)
    router = zenoh.open(zenoh_config("router", [endpoint], identity=router_id, rigs=rigs))
    identity, acl_rigs = require_identity(pki.root, "rig-A", demo=False)
    node = RigNode(
        "rig-A",
        simulated_rig("tremor"),
        params=SIM_DEFAULT.replace(a_h=0.03),
        limits=RuntimeLimits(
            overrun_streak=100_000,
            watchdog_s=5.0,  # a loaded test machine is not what these tests are about
            link_policy="stop",
            link_grace_s=1.0,
            start_needs_config=True,
        ),
        mode="client",
        connect=[endpoint],
        journal_dir=tmp_path / "journal",
        identity=identity,
        acl_rigs=acl_rigs,
    )
    node.start()
    attacker = zenoh.open(_client_config(pki, "rig-B", endpoint))
    prepare(database_url)
    settings = Settings(
        database_url=database_url,
        secret_key=SecretStr(SECRET),
        zenoh_mode="client",
        zenoh_connect=[endpoint],
        pki_dir=str(pki.root),
        rig_lost_grace_s=3.0,
    )
    app = create_app(settings, bridge=True)
    clinic_killed: dict[str, bool] = {}
    try:
        with TestClient(app) as client:
            patient = ready(client)
            r = client.post("/api/sessions", json={"patient_id": patient, "rig_id": "rig-A"})
            assert r.status_code == 201, r.text
            session_id = r.json()["id"]
            made = Clinic(router, endpoint, node, attacker, client, session_id, patient)
            yield made
            clinic_killed["yes"] = made.killed
    finally:
        app.state.db.engine.dispose()
        attacker.close()
        if not clinic_killed.get("yes"):
            node.stop()
        router.close()


def _stop_and_check(c: Clinic) -> dict[str, Any]:
    """Stop the session as the therapist would (once it has stored over a second of
    samples); it must have every real sample."""
    wait_for(lambda: _detail(c)["samples_stored"] > 1200)
    stop = c.client.post(f"/api/sessions/{c.session_id}/stop", json={"reason": "done"})
    assert stop.status_code == 200 and stop.json()["accepted"], stop.text
    body: dict[str, Any] = wait_for(lambda: finished(c.client, c.session_id), timeout=30.0)
    assert body["state"] == "stopped"
    expected = body["last_seq"] - body["first_seq"] + 1
    assert body["samples_stored"] == expected > 1000
    assert body["metrics"]["missing_samples"] == 0
    # Every stored sample is the rig's own, none forged.
    frames = c.rig.core.replay(body["first_seq"], body["last_seq"], c.session_id)
    own = np.concatenate([f.samples for f in frames])
    assert own.size == expected
    csv = c.client.get(f"/api/sessions/{c.session_id}/export.csv").text.splitlines()
    assert len(csv) == expected + 1
    # ... sample for sample: the same sequence numbers and the same forces.
    header = csv[0].split(",")
    rows = [line.split(",") for line in csv[1:]]
    seq = np.array([int(r[header.index("seq")]) for r in rows])
    f_h = np.array([float(r[header.index("f_h_0_N")]) for r in rows], dtype=np.float32)
    order = np.argsort(own["seq"])
    assert np.array_equal(seq, own["seq"][order].astype(np.int64))
    step = 2.0**-7  # N: the resolution f_h is stored at (server.sessions.store)
    assert np.allclose(f_h, own["f_h"][order][:, 0], rtol=0.0, atol=step)
    return body


def _forged_frame(rig: str, session: str, first_seq: int, n: int = 100) -> bytes:
    samples = np.zeros(n, dtype=SAMPLE_DTYPE)
    samples["seq"] = np.arange(first_seq, first_seq + n, dtype=np.uint64)
    samples["x"] = 9.0  # nonsense a real rig never reports
    return encode(TelemetryFrame(rig=rig, session=session, samples=samples))


def _unknown_sessions(client: TestClient, rig: str) -> float:
    total = 0.0
    for line in client.get("/metrics").text.splitlines():
        ours = line.startswith("rehab_protocol_violations_total{") and f'rig="{rig}"' in line
        if ours and 'kind="unknown-session"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def _attacker_canary(c: Clinic, first: bool = False) -> None:
    """What the attacker (rig-B) may send: a frame on its own telemetry key, of a session
    the server does not know (counted as ``unknown-session``). Sent after its forged
    messages on the same session, its arrival at the server proves the router took those
    first (one link, in order). ``first``: sent until it arrives (a put made before the
    routes exist is lost), to establish the path before anything is forged."""
    before = _unknown_sessions(c.client, "rig-B")

    def put() -> None:
        made_up = uuid.uuid4().hex[:16]  # a new one each time: each is counted once
        c.attacker.put(RigKeys("rig-B").telemetry, _forged_frame("rig-B", made_up, 0, 10))

    if first:

        def heard() -> bool:
            if _unknown_sessions(c.client, "rig-B") > before:
                return True
            put()
            return False

        wait_for(heard)
        return
    put()
    wait_for(lambda: _unknown_sessions(c.client, "rig-B") > before)


def test_a_config_request_and_commands_from_another_rig_do_nothing(clinic: Clinic) -> None:
    c = clinic
    before = c.rig.core.params
    _attacker_canary(c, first=True)
    c.attacker.put(
        A.config_request,
        encode(
            ConfigRequest(
                request_id="evil1", params=RegionParams(a_h=0.3, k1=before.k1 * 2), ramp_s=0.0
            )
        ),
    )
    kinds: tuple[CommandKind, ...] = ("estop", "reset", "stop")
    for kind in kinds:
        c.attacker.put(A.command, encode(Command(command_id=f"evil-{kind}", kind=kind)))
    _attacker_canary(c)  # the router has taken (and refused) what rig-B sent
    # A legitimate configuration on the same key, sent after: once the rig has applied it,
    # it would have had the forged ones first.
    r = c.client.patch(f"/api/patients/{c.patient}", json={"a_h": 0.035, "reason": "canary"})
    assert r.status_code == 200 and r.json()["live_config"]["accepted"], r.text
    assert c.rig.core.params == before.replace(a_h=0.035)  # k1 as it was, a_h the server's
    assert c.rig.core.state.value == "running" and c.rig.core.session_id == c.session_id
    _stop_and_check(c)  # and a legitimate command on the same key: the server's stop


def test_a_start_on_an_idle_rig_from_another_rig_does_nothing(clinic: Clinic) -> None:
    c = clinic
    wait_for(lambda: _detail(c)["samples_stored"] > 0)
    _stop_and_check(c)
    wait_for(lambda: c.rig.core.state.value != "running")
    state = c.rig.core.state.value
    _attacker_canary(c, first=True)
    made_up = uuid.uuid4().hex[:16]
    c.attacker.put(
        A.command, encode(Command(command_id="evil-start", kind="start", session_id=made_up))
    )
    _attacker_canary(c)
    # A legitimate command on the same key afterwards (a reset, which an idle rig takes
    # and does nothing with): its answer comes after the rig had the forged start.
    reset = c.client.post("/api/rigs/rig-A/reset", json={"reason": "canary"})
    assert reset.status_code == 200 and reset.json()["accepted"], reset.text
    assert c.rig.core.state.value == state and c.rig.core.session_id != made_up


def test_forged_telemetry_is_never_stored(clinic: Clinic) -> None:
    c = clinic
    _attacker_canary(c, first=True)
    ahead = c.rig.core.seq + 200
    for i in range(10):  # on the real rig's key and on a made-up rig's key
        c.attacker.put(A.telemetry, _forged_frame("rig-A", c.session_id, ahead + 100 * i))
        c.attacker.put(
            RigKeys("rig-X").telemetry, _forged_frame("rig-X", c.session_id, ahead + 100 * i)
        )
    c.attacker.put(A.telemetry, _forged_frame("rig-A", c.session_id, ahead + 10**8))
    _attacker_canary(c)  # the router took them all (and refused them)
    wait_for(lambda: c.rig.core.seq > ahead + 1500)  # the rig's own samples there
    body = _stop_and_check(c)  # sample for sample the rig's own
    assert body["last_seq"] < ahead + 10**8


def test_a_forged_session_end_does_not_end_the_session(clinic: Clinic) -> None:
    c = clinic
    _attacker_canary(c, first=True)
    event = Event(
        kind="session_ended",
        t=4.9,
        seq=c.rig.core.seq,
        session_id=c.session_id,
        detail="completed",
        snapshot={"last_seq": c.rig.core.seq},
    )
    # As on a loaded server, whose last status from rig-A running the session is older
    # than SETTLE_S: the forged end must be refused for being rig-B's word about rig-A's
    # session, not because rig-A happened to speak just before (the flake CI once found).
    c.client.app.state.bridge._ran.clear()  # type: ignore[attr-defined]
    c.attacker.put(A.event, encode(event))
    c.attacker.put(RigKeys("rig-B").event, encode(event))  # its own key, another's session
    _attacker_canary(c)  # handled after both, by the same worker, in order
    body = c.client.get(f"/api/sessions/{c.session_id}").json()
    assert body["state"] == "running"
    assert c.rig.core.state.value == "running"
    _stop_and_check(c)


def test_forged_liveliness_neither_adds_a_rig_nor_keeps_one_running(clinic: Clinic) -> None:
    c = clinic
    _attacker_canary(c, first=True)
    ghost = c.attacker.liveliness().declare_token(RigKeys("rig-GHOST").alive)
    fake_server = c.attacker.liveliness().declare_token(SERVER_ALIVE)
    _attacker_canary(c)  # declared on the same link before it: the router has them
    rigs = {r["id"] for r in c.client.get("/api/rigs").json()}
    assert "rig-GHOST" not in rigs and "rig-A" in rigs
    # The real server goes away: the rig's lost-link stop comes despite the forged token.
    c.client.app.state.bridge.stop()  # type: ignore[attr-defined]
    c.client.app.state.bridge = None  # type: ignore[attr-defined]
    wait_for(lambda: c.rig.core.state.value != "running", timeout=15.0)
    ghost.undeclare()
    fake_server.undeclare()


def test_a_passive_listener_hears_nothing(clinic: Clinic, pki: Pki) -> None:
    c = clinic
    heard: list[str] = []
    subs = [
        c.attacker.declare_subscriber(k, lambda s: heard.append(str(s.key_expr)))
        for k in (A.config_request, A.event, A.command, A.telemetry, A.status, "rehab/**")
    ]
    # What rig-B may hear: its own commands. The canary, sent by the server on this path.
    own: list[bytes] = []
    subs.append(c.attacker.declare_subscriber(
        RigKeys("rig-B").command, lambda s: own.append(s.payload.to_bytes())))  # fmt: skip
    with pytest.raises(zenoh.ZError):  # and someone without a certificate cannot even join
        zenoh.open(plain_config("client", [c.endpoint]))
    bus = c.client.app.state.bridge.session  # type: ignore[attr-defined]

    def canary(text: str) -> bool:
        payload = encode(Command(command_id=text, kind="reset"))
        if payload in own:
            return True
        bus.put(RigKeys("rig-B").command, payload)
        return False

    wait_for(lambda: canary("canary-0"))  # rig-B's subscriptions are in place
    r = c.client.patch(
        f"/api/patients/{c.patient}", json={"a_h": 0.045, "reason": "Ada is doing well"}
    )
    assert r.status_code == 200 and r.json()["live_config"]["accepted"], r.text
    # The rig published a status after the change (the server has it); the server's canary
    # goes after that through the router: rig-B would have had all of it first.
    live = c.client.app.state.bridge.live["rig-A"]  # type: ignore[attr-defined]
    wait_for(lambda: live.status is not None and live.status.params.get("a_h") == 0.045)
    wait_for(lambda: canary("canary-1"))
    # (rehab/** matches the canary in the attacker's own session: only others' keys count.)
    assert [k for k in heard if not k.startswith("rehab/rig/rig-B/")] == []
    for sub in subs:
        sub.undeclare()
    _stop_and_check(c)


def _violations(client: TestClient, kind: str) -> float:
    total = 0.0
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("rehab_protocol_violations_total{") and f'kind="{kind}"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_a_stolen_rig_certificate_still_cannot_corrupt_the_session(
    clinic: Clinic, pki: Pki, caplog: pytest.LogCaptureFixture
) -> None:
    """Defence in depth: the attacker holds rig-A's own certificate, so the ACL lets it
    publish on rig-A's keys; the bridge's checks refuse, count and log what it forges."""
    c = clinic
    caplog.set_level("WARNING", logger="rehab.bridge")
    before = {k: _violations(c.client, k) for k in ("seq-ahead", "rig-mismatch")}
    before["event"] = _violations(c.client, "event-contradicts-status")
    thief = zenoh.open(_client_config(pki, "rig-A", c.endpoint))
    try:
        heard_from(c, thief)
        seq = c.rig.core.seq
        thief.put(A.telemetry, _forged_frame("rig-A", c.session_id, seq + 10**8))
        thief.put(A.telemetry, _forged_frame("rig-X", c.session_id, seq + 100))
        stale = Event(
            kind="session_ended",
            t=1.0,
            seq=max(0, seq - 1000),
            session_id=c.session_id,
            detail="completed",
            snapshot={"last_seq": max(0, seq - 1000)},
        )
        thief.put(A.event, encode(stale))
        wait_for(lambda: _violations(c.client, "seq-ahead") > before["seq-ahead"])
        wait_for(lambda: _violations(c.client, "rig-mismatch") > before["rig-mismatch"])
        wait_for(lambda: _violations(c.client, "event-contradicts-status") > before["event"])
    finally:
        thief.close()
    assert c.client.get(f"/api/sessions/{c.session_id}").json()["state"] == "running"
    assert any("refused from rig rig-A (seq-ahead)" in r.getMessage() for r in caplog.records)
    body = _stop_and_check(c)
    assert body["last_seq"] < seq + 10**8


# ---------------------------------------------------------------- the rig is the authority
# A thief holds rig-A's own certificate: the ACL lets it publish on rig-A's keys. Each test
# first proves its messages reach the server (a canary it sends after the forged ones, on
# the same key, that the server handles in order), then that the forged ones changed
# nothing the rig did not do.


def _detail(c: Clinic) -> dict[str, Any]:
    body: dict[str, Any] = c.client.get(f"/api/sessions/{c.session_id}").json()
    return body


def _guard_event(c: Clinic, text: str) -> bytes:
    """A harmless event (a guard notice) at the rig's current sample: the canary."""
    seq = c.rig.core.seq
    return encode(
        Event(kind="guard", t=seq / 1000.0, seq=seq, session_id=c.session_id, detail=text)
    )


def _recorded(c: Clinic, text: str) -> bool:
    return any(e["detail"] == text for e in _detail(c)["events"])


def heard_from(c: Clinic, session: zenoh.Session) -> None:
    """A first canary, sent until the session's record shows it (a put made before the
    route exists is lost): the thief's messages reach the server."""
    wait_for(lambda: _detail(c)["samples_stored"] > 0)

    def heard() -> bool:
        if _recorded(c, "canary-0"):
            return True
        session.put(A.event, _guard_event(c, "canary-0"))
        return False

    wait_for(heard)


@pytest.fixture
def thief(clinic: Clinic, pki: Pki) -> Iterator[zenoh.Session]:
    """A session with rig-A's stolen certificate, heard by the server."""
    session = zenoh.open(_client_config(pki, "rig-A", clinic.endpoint))
    try:
        heard_from(clinic, session)
        yield session
    finally:
        session.close()


def _after(c: Clinic, thief: zenoh.Session, text: str) -> None:
    """Send the canary after what was forged and wait until the session's record has it:
    the bridge handles one rig's messages in order, so the forged ones were handled."""
    thief.put(A.event, _guard_event(c, text))
    wait_for(lambda: _recorded(c, text))


@pytest.mark.parametrize("kind", ["session_ended", "safety_stop"])
def test_a_forged_end_or_stop_ahead_of_the_rig_leaves_the_session_running(
    clinic: Clinic, thief: zenoh.Session, kind: str
) -> None:
    """Findings 1 and 2: an end or a safety stop said to come after the rig's newest
    sample (far ahead, or just ahead) is not the rig's: its status still runs the session."""
    c = clinic
    ahead, contradicted = (
        _violations(c.client, "seq-ahead"),
        _violations(c.client, "event-contradicts-status"),
    )
    detail = "completed" if kind == "session_ended" else "entered SS-SR"
    forged_seqs = []
    for lead in (5000, 10):
        seq = c.rig.core.seq + lead
        forged_seqs.append(seq)
        forged = Event(kind=kind, t=seq / 1000.0, seq=seq, session_id=c.session_id,  # type: ignore[arg-type]
                       detail=detail, snapshot={"last_seq": seq})  # fmt: skip
        thief.put(A.event, encode(forged))
    _after(c, thief, "canary-1")
    wait_for(lambda: _violations(c.client, "seq-ahead") > ahead)
    wait_for(lambda: _violations(c.client, "event-contradicts-status") > contradicted)
    body = _detail(c)
    assert body["state"] == "running", body["reason"]
    assert c.rig.core.state.value == "running" and c.rig.core.session_id == c.session_id
    assert [e for e in body["events"] if e["kind"] == kind] == []
    ended = _stop_and_check(c)  # the rig's own end is recorded, none of the forged ones
    assert [e for e in ended["events"] if e["seq"] in forged_seqs] == []
    assert ended["metrics"]["safety_stops"] == 0


def test_frames_ahead_of_the_rig_are_refused_and_never_displace_its_samples(
    clinic: Clinic, thief: zenoh.Session
) -> None:
    """Finding 3: 500 samples of 123 N a few seconds ahead of the rig: refused when they
    come, so the rig's own samples are the ones stored when it gets there."""
    c = clinic
    ahead, mismatch = _violations(c.client, "seq-ahead"), _violations(c.client, "rig-mismatch")
    first = c.rig.core.seq + 3000
    for i in range(5):
        frame = np.zeros(100, dtype=SAMPLE_DTYPE)
        frame["seq"] = np.arange(first + 100 * i, first + 100 * (i + 1), dtype=np.uint64)
        frame["f_h"] = 123.0
        frame["flags"] = 64
        thief.put(A.telemetry, encode(TelemetryFrame(rig="rig-A", session=c.session_id,
                                                     samples=frame)))  # fmt: skip
    # The canary on the same key: a frame naming another rig, refused by the same worker.
    thief.put(A.telemetry, _forged_frame("rig-X", c.session_id, first))
    wait_for(lambda: _violations(c.client, "rig-mismatch") > mismatch)
    assert _violations(c.client, "seq-ahead") >= ahead + 5
    wait_for(lambda: c.rig.core.seq > first + 1000)
    body = _stop_and_check(c)  # every stored sample is the rig's own, 123 N nowhere
    assert body["last_seq"] > first + 500


def test_a_forged_config_applied_changes_nothing_and_the_session_stays_readable(
    clinic: Clinic, thief: zenoh.Session
) -> None:
    """Finding 4: a parameter change the server never asked for, in the name of an
    administrator, with a value outside the law's bounds."""
    c = clinic
    params = dict(_detail(c)["params"])
    seq = c.rig.core.seq
    forged = Event(kind="config_applied", t=seq / 1000.0, seq=seq, session_id=c.session_id,
                   detail="request evil00000000001",
                   snapshot={"params": {**params, "k1": 1.0}, "user": "rt_admin"})  # fmt: skip
    thief.put(A.event, encode(forged))
    # A real live change afterwards: recorded in the therapist's name, not the thief's.
    r = c.client.patch(f"/api/patients/{c.patient}", json={"a_h": 0.04, "reason": "better"})
    assert r.status_code == 200 and r.json()["live_config"]["accepted"], r.text
    _after(c, thief, "canary-1")
    wait_for(lambda: _detail(c)["param_changes"])
    body = _detail(c)
    assert body["params"]["k1"] == params["k1"]
    assert [(ch["user"], ch["params"]["after"]) for ch in body["param_changes"]] == [
        ("tina", {"a_h": 0.04})
    ]
    for path in ("series", "overview"):
        got = c.client.get(f"/api/sessions/{c.session_id}/{path}")
        assert got.status_code == 200, got.text
    _stop_and_check(c)
    assert c.client.get(f"/api/sessions/{c.session_id}/overview").status_code == 200


def test_a_forged_liveliness_token_does_not_keep_a_dead_rig_running(
    clinic: Clinic, thief: zenoh.Session
) -> None:
    """Finding 5: the thief declares rig-A's token; the real controller dies mid-session.
    The rig is alive while its status and telemetry come, not while a token exists: the
    session is aborted after the grace (3 s here) for lost contact."""
    c = clinic
    token = thief.liveliness().declare_token(A.alive)
    try:
        c.kill()  # as a crash: the session stays open on the rig
        body = wait_for(lambda: (b := _detail(c))["state"] != "running" and b, timeout=40.0)
        assert body["state"] == "aborted" and "lost contact" in body["reason"], body
        rigs = {r["id"]: r for r in c.client.get("/api/rigs").json()}
        assert not rigs["rig-A"]["online"]
    finally:
        token.undeclare()


def _end_on_the_server_only(c: Clinic, reason: str) -> None:
    """The server's record says the session ended while the rig still runs it (what a
    forged end did before, or a stop that no rig answered)."""
    from server.db import utcnow
    from server.sessions.models import TherapySession

    with c.client.app.state.db.writer() as db:  # type: ignore[attr-defined]
        row = db.get(TherapySession, c.session_id)
        assert row is not None and row.state == "running"
        row.state, row.reason, row.ended_at = "aborted", reason, utcnow()
        db.commit()


def _rig_ran_it(c: Clinic) -> bool:
    return c.rig.core.state.value == "running" and c.rig.core.session_id == c.session_id


def test_the_therapists_stop_works_while_the_rig_runs_the_session_whatever_the_record(
    clinic: Clinic,
) -> None:
    c = clinic
    c.client.app.state.bridge.reconcile_s = None  # type: ignore[attr-defined]  # the Stop's work
    wait_for(lambda: _detail(c)["samples_stored"] > 0)
    _end_on_the_server_only(c, "closed on the server")
    assert _rig_ran_it(c)
    stop = c.client.post(f"/api/sessions/{c.session_id}/stop", json={"reason": "done"})
    assert stop.status_code == 200 and stop.json()["accepted"], stop.text
    wait_for(lambda: not _rig_ran_it(c))
    # The emergency stop, too, whatever the record says.
    estop = c.client.post(f"/api/sessions/{c.session_id}/estop")
    assert estop.status_code == 200 and estop.json()["accepted"], estop.text
    assert c.rig.core.state.value == "estop"


def test_a_session_the_server_ended_that_the_rig_still_runs_is_stopped_and_said_in_words(
    clinic: Clinic,
) -> None:
    c = clinic
    wait_for(lambda: _detail(c)["samples_stored"] > 0)
    _end_on_the_server_only(c, "closed on the server")
    wait_for(lambda: not _rig_ran_it(c))
    notices = wait_for(lambda: [e for e in _detail(c)["events"] if e["kind"] == "server_notice"])
    words = notices[0]["detail"]
    assert "still running this session" in words and "stopped the rig" in words, words
    assert "aborted (closed on the server)" in words
    audit = c.client.get(f"/api/audit?entity=session&entity_id={c.session_id}").json()
    assert "rig_stopped_by_server" in [a["action"] for a in audit]


def test_a_forged_end_with_a_forged_status_to_confirm_it_still_changes_nothing(
    clinic: Clinic, thief: zenoh.Session
) -> None:
    """The thief also forges the rig's status (idle, just after its forged end): one status
    among the rig's own, which run the session five times a second, is not believed."""
    from controller.protocol import Status
    from controller.protocol.messages import LoopStats

    c = clinic
    contradicted = _violations(c.client, "event-contradicts-status")
    seq = c.rig.core.seq + 10
    loop = LoopStats(rate_hz=1000.0, ticks=seq, period_mean_us=1000.0, jitter_p50_us=1.0,
                     jitter_p99_us=5.0, jitter_max_us=9.0, overruns=0, queue_depth=0,
                     dropped_samples=0, frames_sent=seq // 50, frames_held=100,
                     malformed_messages=0)  # fmt: skip
    end = Event(kind="session_ended", t=seq / 1000.0, seq=seq, session_id=c.session_id,
                detail="completed", snapshot={"last_seq": seq})  # fmt: skip
    idle = Status(rig="rig-A", state="idle", seq=seq + 60, t=seq / 1000.0 + 0.06, loop=loop)
    thief.put(A.event, encode(end))
    thief.put(A.status, encode(idle))
    _after(c, thief, "canary-1")
    wait_for(lambda: _violations(c.client, "event-contradicts-status") > contradicted)
    body = _detail(c)
    assert body["state"] == "running", body["reason"]
    assert _rig_ran_it(c)
    ended = _stop_and_check(c)
    assert [e for e in ended["events"] if e["seq"] == seq] == []
