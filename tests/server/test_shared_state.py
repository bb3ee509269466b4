"""Two API replicas (two ``create_app`` on ONE real database: a SQLite file, and PostgreSQL
when ``REHAB_TEST_DATABASE_URL`` is set) behave like one: the sign-in backoff and the
patient's screens' pairings are in the database (``server.auth.throttle_store``,
``server.display.stored``), not in either process."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select

from server.app import create_app
from server.audit.models import AuditEntry
from server.auth.throttle_store import LoginThrottle, StoredBackoff
from server.db import Database
from server.display import capability
from server.display.stored import RECHECK_S, StoredPairings
from server.errors import DomainError
from server.insight.models import LatestWhatIf
from server.rigs.models import Rig
from server.settings import Settings
from tests.server.conftest import PASSWORD, SECRET, build_app, migrate, signed_in
from tests.server.insight_sessions import EDGE_RIDER, add_patient, store_session
from tests.server.test_display import _events, _serve
from tests.waiting import wait_for

RIG = "rig-shared"


class Clock:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def replicas(settings: Settings) -> Iterator[tuple[FastAPI, FastAPI]]:
    """Replica A (with the users ``admin``, ``tina``, ``eddie``) and replica B: two apps, one
    database, a known rig; sign-ins may fail 3 times for free, then are blocked 10 min."""
    limits = {"login_free_failures_account": 3, "login_backoff_base_s": 600.0,
              "login_backoff_max_s": 3600.0}  # fmt: skip
    settings = settings.model_copy(update=limits)
    a = build_app(settings)
    b = create_app(settings, bridge=False)
    with a.state.db.writer() as db:
        db.add(Rig(id=RIG, name=RIG))
        db.commit()
    try:
        yield a, b
    finally:
        a.state.db.engine.dispose()
        b.state.db.engine.dispose()


def _login(app: FastAPI, password: str) -> Any:
    """A sign-in as ``tina`` from a browser that never signed in (no device cookie)."""
    with TestClient(app) as browser:
        return browser.post("/api/auth/login", json={"username": "tina", "password": password})


def test_failures_spread_over_two_replicas_get_the_free_allowance_once(
    replicas: tuple[FastAPI, FastAPI],
) -> None:
    a, b = replicas
    wrong = "a wrong guess, spread out"
    # Three free failures, alternated; the fourth (through A) blocks the account.
    codes = [_login(app, wrong).status_code for app in (a, b, b, a)]
    assert codes == [401, 401, 401, 401]
    blocked = _login(b, PASSWORD)  # the right password, through the other replica
    assert blocked.status_code == 429, blocked.text
    assert blocked.json()["type"] == "urn:rehab:problem:login-throttled"
    assert 590 <= int(blocked.headers["retry-after"]) <= 600
    assert _login(a, PASSWORD).status_code == 429
    with a.state.db.sessions() as db:
        row = db.scalars(select(LoginThrottle).where(LoginThrottle.key == "account:tina")).one()
        assert row.failures == 4


def test_a_sign_in_through_one_replica_forgets_the_failures_counted_by_the_other(
    replicas: tuple[FastAPI, FastAPI],
) -> None:
    a, b = replicas
    wrong = "a wrong guess, then the right one"
    assert [_login(a, wrong).status_code for _ in range(2)] == [401, 401]
    assert _login(b, PASSWORD).status_code == 200  # forgets the account's two failures
    # Three free failures again through A (had B not forgotten, the 4th would block the 5th).
    assert [_login(a, wrong).status_code for _ in range(3)] == [401, 401, 401]
    assert _login(a, PASSWORD).status_code == 200


def test_two_replicas_first_failures_of_a_key_at_once_are_both_counted(
    database_url: str,
) -> None:
    """Two replicas failing the same new keys at the same moment: each key one row with both
    failures (PostgreSQL: no duplicate-key error from two inserts; SQLite: the write lock)."""
    migrate(database_url)
    dbs = [Database(database_url), Database(database_url)]
    backoffs = [StoredBackoff(d, free=5, base_s=1.0, max_s=300.0, forget_s=900.0) for d in dbs]
    keys = [f"account:race-{i}" for i in range(40)]
    start = threading.Barrier(2)
    errors: list[BaseException] = []

    def fail_each(backoff: StoredBackoff) -> None:
        for key in keys:
            start.wait(timeout=30)
            try:
                backoff.failure(key)
            except BaseException as exc:  # reported below
                errors.append(exc)

    threads = [threading.Thread(target=fail_each, args=(b,)) for b in backoffs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    try:
        assert not errors, errors[:3]
        with dbs[0].sessions() as session:
            rows = session.execute(select(LoginThrottle.key, LoginThrottle.failures)).all()
        assert dict(rows) == dict.fromkeys(keys, 2)
    finally:
        for d in dbs:
            d.engine.dispose()


def test_a_pairing_code_is_claimed_once_when_two_replicas_receive_it_at_once(
    database_url: str,
) -> None:
    migrate(database_url)
    dbs = [Database(database_url), Database(database_url)]
    replicas = [StoredPairings(SECRET, db=db) for db in dbs]
    codes = [replicas[0].pair(RIG, "tina")[0].code for _ in range(20)]
    start = threading.Barrier(2)
    claimed: list[list[str]] = [[], []]
    refused: list[int] = []

    def claim_each(i: int) -> None:
        for code in codes:
            start.wait(timeout=30)
            try:
                claimed[i].append(replicas[i].claim(code)[0].id)
            except DomainError as exc:
                refused.append(exc.status)

    threads = [threading.Thread(target=claim_each, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    try:
        assert refused == [404] * len(codes)
        assert len(claimed[0]) + len(claimed[1]) == len(codes)  # each once, by either
        assert len(set(claimed[0] + claimed[1])) == len(codes)
    finally:
        for db in dbs:
            db.engine.dispose()


def _stream(base: str, token: str, events: list[str], opened: threading.Event) -> None:
    """Read the screen's stream into ``events`` (their types) until it ends."""
    headers = {capability.HEADER: token}
    with (
        httpx.Client(base_url=base, timeout=30.0) as screen,
        screen.stream("GET", f"/api/display/{RIG}/stream", headers=headers) as r,
    ):
        events.append(str(r.status_code))
        opened.set()
        for event in _events(r.iter_lines()):
            events.append(event["type"])


def test_a_screen_paired_through_one_replica_claims_streams_and_is_unpaired_through_the_other(
    replicas: tuple[FastAPI, FastAPI],
) -> None:
    a, b = replicas
    recheck = Clock()  # replica A's clock of its streams' rechecks, moved by hand
    a.state.display_pairings = StoredPairings(SECRET, db=a.state.db, clock=recheck)
    base_a, server_a, thread_a = _serve(a)
    base_b, server_b, thread_b = _serve(b)
    try:
        with signed_in(a, "tina") as tina_a, signed_in(b, "tina") as tina_b:
            code = tina_a.post(f"/api/display/{RIG}/pair").json()["code"]
            with TestClient(b) as screen_b:
                claim = screen_b.post("/api/display/claim", json={"code": code})
            assert claim.status_code == 200, claim.text
            assert claim.json()["rig_id"] == RIG
            token = claim.json()["token"]
            with TestClient(a) as screen_a:  # claimed once, whichever replica is asked
                assert screen_a.post("/api/display/claim", json={"code": code}).status_code == 404
            assert tina_b.get(f"/api/display/{RIG}/pair").json()["screens"] == 1
            # The token streams on B (which claimed it) and on A (which paired it).
            with httpx.Client(base_url=base_b, timeout=30.0) as screen:
                headers = {capability.HEADER: token}
                with screen.stream("GET", f"/api/display/{RIG}/stream", headers=headers) as r:
                    assert r.status_code == 200
                    assert next(_events(r.iter_lines()))["type"] == "frame"
            events: list[str] = []
            opened = threading.Event()
            reader = threading.Thread(target=_stream, args=(base_a, token, events, opened))
            reader.start()
            assert opened.wait(30)
            wait_for(lambda: "frame" in events, timeout=30, why=lambda: str(events))
            assert events[0] == "200"
            # Unpaired through B: A's open stream ends once RECHECK_S has passed on A's clock.
            unpaired = tina_b.delete(f"/api/display/{RIG}/pair")
            assert unpaired.json() == {"rig_id": RIG, "unpaired": 1}, unpaired.text
            recheck.now += RECHECK_S
            wait_for(lambda: "unpaired" in events, timeout=30, why=lambda: str(events[-5:]))
            reader.join(timeout=30)
            assert events[-1] == "unpaired" and set(events[1:-1]) == {"frame"}
            for base in (base_a, base_b):  # the capability is refused on both from then on
                again = httpx.get(
                    f"{base}/api/display/{RIG}/stream",
                    headers={capability.HEADER: token},
                    timeout=30.0,
                )
                assert again.status_code == 401 and "unpaired" in again.text, base
            assert tina_a.get(f"/api/display/{RIG}/pair").json()["screens"] == 0
    finally:
        for server, thread in ((server_a, thread_a), (server_b, thread_b)):
            server.should_exit = True
            thread.join(timeout=15.0)


def test_a_what_if_run_through_one_replica_is_adopted_through_the_other(
    replicas: tuple[FastAPI, FastAPI],
) -> None:
    """ "Adopt" refers to the user's latest what-if on the session, which is in the database
    (``what_if_latest``), not in the replica that ran it: a what-if through A is adopted
    through B with A's prediction as the reason; B still refuses an a_h nobody tried."""
    a, b = replicas
    pid = add_patient(a.state.db)
    sid = store_session(a.state.db, pid, EDGE_RIDER, a_h=0.02, duration=10.0)
    url = f"/api/sessions/{sid}/what-if"
    with signed_in(a, "tina") as tina_a, signed_in(b, "tina") as tina_b:
        ran = tina_a.post(url, json={"a_h": 0.03})
        assert ran.status_code == 200, ran.text
        with b.state.db.sessions() as db:  # what B knows of it is the database's row
            latest = db.get(LatestWhatIf, ("tina", sid))
            assert latest is not None and latest.a_h == pytest.approx(0.03)
            assert latest.reason == ran.json()["adopt"]["reason"]
        assert tina_b.post(f"{url}/adopt", json={"a_h": 0.025}).status_code == 409  # canary
        adopted = tina_b.post(f"{url}/adopt", json={"a_h": 0.03})
        assert adopted.status_code == 200, adopted.text
        assert tina_a.get(f"/api/patients/{pid}").json()["a_h"] == pytest.approx(0.03)
    with a.state.db.sessions() as db:
        entry = db.scalars(select(AuditEntry).where(AuditEntry.action == "parameter_changed")).one()
    assert entry.reason == ran.json()["adopt"]["reason"]
