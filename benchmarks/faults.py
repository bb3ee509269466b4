"""Fault injection on loopback: the whole product in separate processes (a Zenoh router, one
simulated rig's controller, the session server on a SQLite file or a PostgreSQL database),
one therapy session per fault, and a table of what happened.

    rehab faults [--list] [--only NAME ...] [--postgres URL] [--json FILE]
    python -m benchmarks.faults ...   (the same)

Each row: the samples the rig produced for the session (its own span, ``last_seq −
first_seq + 1``; after a controller ``kill -9``, what its journal holds), the samples stored,
the samples lost (produced − stored), the session's final state and reason, the audit rows
written about the session, and the rig loop's jitter (p99 and max of |period − 1 ms|, µs)
and overruns while the fault lasted, read from the rig's own status messages.

Everything listens on 127.0.0.1 only; each fault is bounded in time (the whole run takes a
few minutes). PostgreSQL faults use a database of their own on the server given, never
anybody else's.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent
RIG = "rig-f"
PASSWORD = "faults-password-0123456789"
SECRET = "faults-benchmark-secret-" + "x" * 32
STARTUP_S = 300.0  # s a process may take to start (its imports on a loaded machine)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Row:
    fault: str
    produced: int = 0
    stored: int = 0
    lost: int = 0
    state: str = ""
    reason: str = ""
    audit: list[str] = field(default_factory=list)
    jitter_p99_us: float = 0.0
    jitter_max_us: float = 0.0
    overruns: int = 0
    note: str = ""


class StatusWatch:
    """The rig's status messages, from a Zenoh session of our own on the router."""

    def __init__(self, router: str) -> None:
        import zenoh

        from controller.protocol import RigKeys
        from controller.protocol.transport import zenoh_config

        self.session = zenoh.open(zenoh_config("client", connect=[router]))
        self.keys = RigKeys(RIG)
        self.latest: Any = None
        self._window: list[Any] | None = None
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(self.keys.status, self._on)

    def _on(self, sample: Any) -> None:
        from controller.protocol import decode

        try:
            status = decode(str(sample.key_expr), sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.latest = status
            if self._window is not None:
                self._window.append(status)

    @contextlib.contextmanager
    def window(self, row: Row) -> Iterator[None]:
        """Loop figures over the statuses received while the block runs."""
        with self._lock:
            self._window = []
        try:
            yield
        finally:
            with self._lock:
                seen, self._window = self._window or [], None
            if seen:
                row.jitter_p99_us = max(s.loop.jitter_p99_us for s in seen)
                row.jitter_max_us = max(s.loop.jitter_max_us for s in seen)
                by_process: dict[int, list[int]] = {}
                boot = 0
                last_ticks = -1
                for s in seen:  # a restarted controller counts from zero again
                    if s.loop.ticks < last_ticks:
                        boot += 1
                    last_ticks = s.loop.ticks
                    by_process.setdefault(boot, []).append(s.loop.overruns)
                row.overruns = sum(max(v) - min(v) for v in by_process.values())

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


class JournalWatch:
    """The rig's own record of each session, read (never written) from its journal files
    every 0.1 s while they exist: first and last sample, and the first stopped one."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.spans: dict[str, list[int | None]] = {}  # session → [first, last, first stop]
        self._offsets: dict[str, int] = {}
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.wait(0.1):
            for path in self.folder.glob(f"{RIG}.*.rtj"):
                with contextlib.suppress(OSError):
                    self._read(path)

    def _read(self, path: Path) -> None:
        from controller.protocol import telemetry as tm

        session = path.name[len(RIG) + 1 : -len(".rtj")]
        data = path.read_bytes()
        offset = self._offsets.get(session, 0)
        span = self.spans.setdefault(session, [None, None, None])
        while offset + 4 <= len(data):
            length = int.from_bytes(data[offset : offset + 4], "little")
            if offset + 4 + length > len(data):
                break  # being written
            try:
                frame = tm.decode_frame(data[offset + 4 : offset + 4 + length])
            except ValueError:
                break
            offset += 4 + length
            span[0] = frame.first_seq if span[0] is None else span[0]
            span[1] = frame.last_seq
            if span[2] is None:
                stopped = (frame.samples["flags"] & (tm.FLAG_STOPPED | tm.FLAG_ESTOP)) != 0
                if stopped.any():
                    span[2] = int(frame.samples["seq"][stopped.argmax()])
        self._offsets[session] = offset

    def produced(self, session: str) -> int | None:
        """Samples of the session up to its first stopped one (or its last)."""
        first, last, stop = self.spans.get(session, [None, None, None])
        if first is None or last is None:
            return None
        return (stop if stop is not None else last) - first + 1

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=5.0)


class Stack:
    """The processes of one run and an API client signed in as a therapist and an admin."""

    def __init__(self, work: Path, database_url: str) -> None:
        self.work = work
        self.database_url = database_url
        self.router_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.journal = work / "journal"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.env = {**os.environ, "REHAB_DEMO": "1", "PYTHONUNBUFFERED": "1"}
        self.api = httpx.Client(base_url=self.base, timeout=20.0)
        self.admin = httpx.Client(base_url=self.base, timeout=20.0)
        self.busy_logins = 0  # sign-ins answered 503 (asked again)

    # ---------------------------------------------------------------- processes

    def _spawn(self, name: str, args: list[str], env: dict[str, str] | None = None) -> None:
        log = (self.work / f"{name}.log").open("ab")
        self.procs[name] = subprocess.Popen(
            [sys.executable, *args], cwd=ROOT, env=env or self.env, stdout=log, stderr=log
        )

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        proc = self.procs.pop(name, None)
        if proc is not None and proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def start_router(self, go: Path | None = None) -> None:
        """Start the router (or release the parked one) and wait until it listens: clients
        refuse to open before their router does."""
        log = self.work / "router.log"
        before = log.read_text().count("listening") if log.exists() else 0
        if go is None:
            args = ["-m", "benchmarks.faults", "router", "--listen", self.router_endpoint]
            self._spawn("router", args)
        else:
            go.touch()
            self.procs["router"] = self.procs.pop("next-router")
        self.wait(lambda: log.read_text().count("listening") > before, STARTUP_S, "no router")

    def park_router(self) -> Path:
        go = self.work / f"go-router-{uuid.uuid4().hex[:8]}"
        args = ["-m", "benchmarks.faults", "router", "--listen", self.router_endpoint]
        self._spawn("next-router", [*args, "--go", str(go)])
        self.wait(lambda: Path(f"{go}.parked").exists(), STARTUP_S, "the next router did not park")
        return go

    def start_controller(self) -> None:
        self._spawn(
            "controller",
            ["-m", "server.cli", "controller", "--sim", "--rig", RIG, "--patient", "tremor",
             "--mode", "client", "--connect", self.router_endpoint, "--journal", str(self.journal),
             "--overrun-streak", "100000"],
        )  # fmt: skip

    def park_server(self) -> Path:
        """Start a server process that imports everything, then waits for its go file (so
        a restart after a kill takes the time of a real restart, not of the imports)."""
        go = self.work / f"go-{uuid.uuid4().hex[:8]}"
        self._spawn_server(["--go", str(go)], name="next-server")
        self.wait(lambda: Path(f"{go}.parked").exists(), STARTUP_S, "the next server did not park")
        return go

    def release_server(self, go: Path) -> None:
        go.touch()
        self.procs["server"] = self.procs.pop("next-server")
        self.wait(lambda: self._healthy(), STARTUP_S, "the server did not start")
        self.login()

    def start_server(self) -> None:
        self._spawn_server([], name="server")
        self.wait(lambda: self._healthy(), STARTUP_S, "the server did not start")
        self.login()

    def _spawn_server(self, extra: list[str], name: str) -> None:
        env = {
            **self.env,
            "REHAB_DATABASE_URL": self.database_url,
            "REHAB_SECRET_KEY": SECRET,
            "REHAB_ZENOH_MODE": "client",
            "REHAB_ZENOH_CONNECT": json.dumps([self.router_endpoint]),
            "REHAB_RIG_LOST_GRACE_S": "15",
        }
        args = ["-m", "benchmarks.faults", "serve", "--port", str(self.port), *extra]
        self._spawn(name, args, env)

    def _healthy(self) -> bool:
        try:
            return self.api.get("/healthz", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    def login(self) -> None:
        """Sign both clients in; a 503 (the database busy, on a loaded machine) is asked
        again after its Retry-After, for a minute at most, and noted."""
        for client, user in ((self.api, "tina"), (self.admin, "root")):
            client.cookies.clear()
            end = time.monotonic() + 60.0
            while True:
                r = client.post("/api/auth/login", json={"username": user, "password": PASSWORD})
                if r.status_code != 503 or time.monotonic() > end:
                    break
                self.busy_logins += 1
                time.sleep(float(r.headers.get("Retry-After", "1")))
            r.raise_for_status()
            client.headers["X-CSRF-Token"] = r.json()["csrf_token"]

    def stop_all(self) -> None:
        for name in ("next-server", "server", "controller", "next-router", "router"):
            self.kill(name, signal.SIGTERM)
        self.api.close()
        self.admin.close()

    # ---------------------------------------------------------------- helpers

    @staticmethod
    def wait(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with contextlib.suppress(httpx.HTTPError):
                value = predicate()
                if value:
                    return value
            time.sleep(0.2)
        raise TimeoutError(what)

    def rig(self) -> dict[str, Any]:
        r = self.api.get("/api/rigs")
        r.raise_for_status()
        rows = [row for row in r.json() if row["id"] == RIG]
        return rows[0] if rows else {}

    def ready_rig(self) -> None:
        """The rig online and idle (a latched stop from the last fault reset)."""
        self.wait(lambda: self.rig().get("online"), 180.0, "the rig did not come online")
        if self.rig().get("state") == "running":  # left over by a failed run: end it
            self.api.post(f"/api/rigs/{RIG}/estop")
            time.sleep(0.5)
        if self.rig().get("state") in ("stopped", "estop"):
            self.api.post(f"/api/rigs/{RIG}/reset")
        self.wait(lambda: self.rig().get("state") == "idle", 30.0, "the rig is not idle")

    def patient(self) -> int:
        found = self.api.get("/api/patients", params={"q": "F-001"}).json()
        if found:
            return int(found[0]["id"])
        stages = self.api.get("/api/stages").json()
        r = self.api.post(
            "/api/patients",
            json={"code": "F-001", "name": "Fault Patient", "stage_id": stages[2]["id"]},
        )
        r.raise_for_status()
        return int(r.json()["id"])

    def start_session(self) -> str:
        r = self.api.post(
            "/api/sessions",
            json={"patient_id": self.patient(), "rig_id": RIG, "exercise": {"period": 8.0}},
        )
        if r.status_code != 201:
            raise RuntimeError(f"session not started: {r.status_code} {r.text}")
        return str(r.json()["id"])

    def session(self, session_id: str) -> dict[str, Any]:
        body: dict[str, Any] = self.api.get(f"/api/sessions/{session_id}").json()
        return body

    def audit(self, session_id: str) -> list[str]:
        rows = self.admin.get(
            "/api/audit", params={"entity": "session", "entity_id": session_id}
        ).json()
        return [str(a["action"]) for a in reversed(rows)]


# -------------------------------------------------------------------- the faults


def _baseline(stack: Stack, sid: str, row: Row) -> None:
    time.sleep(5.0)


def _server_kill(seconds: float) -> Callable[[Stack, str, Row], None]:
    """Kill -9 the server, start it again ``seconds`` later; the note gives the time it was
    really away (until it answered again: start-up included)."""

    def fault(stack: Stack, sid: str, row: Row) -> None:
        go = stack.park_server()
        gone = time.monotonic()
        stack.kill("server")
        time.sleep(seconds)
        stack.release_server(go)
        row.note = f"server away {time.monotonic() - gone:.1f} s"
        if stack.busy_logins:
            row.note += f"; {stack.busy_logins} sign-ins answered 503 (database busy), asked again"
        time.sleep(3.0)

    return fault


def _router_kill(stack: Stack, sid: str, row: Row) -> None:
    gone = time.monotonic()
    stack.kill("router")
    time.sleep(5.0)
    stack.start_router()
    row.note = f"router away {time.monotonic() - gone:.1f} s"
    time.sleep(5.0)


def _controller_kill(stack: Stack, sid: str, row: Row) -> None:
    from controller.runtime.frames import SessionJournal

    seq_at_kill = int(stack.rig().get("health", {}).get("seq", 0))
    stack.kill("controller")
    journal = SessionJournal(stack.journal / RIG, RIG, sid)  # what the dead process left
    first, last = journal.first_seq, journal.last_seq
    journal.close()
    if first is not None and last is not None:
        row.produced = last - first + 1
        row.note = "produced = what the journal held at the kill"
    restarted = time.monotonic()
    time.sleep(2.0)
    stack.start_controller()

    def back() -> bool:  # a new process: its sample numbers start again from 0
        rig = stack.rig()
        return bool(rig.get("online")) and int(rig.get("health", {}).get("seq", 0)) < seq_at_kill

    stack.wait(back, 240.0, "the controller did not come back")
    row.note += f"; back online {time.monotonic() - restarted:.0f} s after the kill"
    time.sleep(2.0)


def _sqlite_locked(stack: Stack, sid: str, row: Row) -> None:
    path = stack.database_url.split("///", 1)[1]
    lock = sqlite3.connect(path, timeout=1.0, isolation_level=None)
    lock.execute("BEGIN IMMEDIATE")  # another process holds the write lock
    seen: set[int] = set()
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        with contextlib.suppress(httpx.HTTPError):
            seen.add(stack.api.get("/readyz", timeout=3.0).status_code)
        time.sleep(0.5)
    lock.execute("ROLLBACK")
    lock.close()
    row.note = f"database write-locked 20 s; /readyz answered {sorted(seen)}"
    time.sleep(3.0)


def _pg_admin(stack: Stack) -> Any:
    from sqlalchemy import create_engine, make_url

    url = make_url(stack.database_url)
    return url.database, create_engine(url.set(database="postgres"), isolation_level="AUTOCOMMIT")


def _pg_terminated(stack: Stack, sid: str, row: Row) -> None:
    from sqlalchemy import text

    name, admin = _pg_admin(stack)
    killed = 0
    for _ in range(3):
        time.sleep(1.5)
        with admin.connect() as conn:
            killed += len(
                conn.execute(
                    text(
                        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                        "WHERE datname = :d AND pid <> pg_backend_pid()"
                    ),
                    {"d": name},
                ).all()
            )
    admin.dispose()
    row.note = f"{killed} PostgreSQL backends terminated in 3 rounds"
    time.sleep(3.0)


def _pg_gone(stack: Stack, sid: str, row: Row) -> None:
    from sqlalchemy import text

    name, admin = _pg_admin(stack)
    seen: set[int] = set()
    with admin.connect() as conn:
        conn.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS false'))
        conn.execute(
            text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :d"),
            {"d": name},
        )
    end = time.monotonic() + 10.0
    while time.monotonic() < end:
        with contextlib.suppress(httpx.HTTPError):
            seen.add(stack.api.get("/readyz", timeout=3.0).status_code)
        time.sleep(0.5)
    with admin.connect() as conn:
        conn.execute(text(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true'))
    admin.dispose()
    row.note = f"database refused every connection for 10 s; /readyz answered {sorted(seen)}"
    time.sleep(3.0)


def _flood(stack: Stack, sid: str, row: Row) -> None:
    import numpy as np
    import zenoh

    from controller.protocol import RigKeys, TelemetryFrame, encode
    from controller.protocol import telemetry as tm
    from controller.protocol.transport import zenoh_config

    keys = RigKeys(RIG)
    rng = np.random.default_rng(0)
    samples = np.zeros(50, dtype=tm.SAMPLE_DTYPE)
    samples["seq"] = np.arange(50)
    start = time.monotonic()
    with zenoh.open(zenoh_config("client", connect=[stack.router_endpoint])) as z:
        time.sleep(1.0)
        for i in range(50_000):
            kind = i % 3
            if kind == 0:  # valid frames of sessions nobody started
                frame = TelemetryFrame(RIG, f"ghost-{i % 100}", samples)
                z.put(keys.telemetry, encode(frame))
            elif kind == 1:  # malformed telemetry
                z.put(keys.telemetry, rng.bytes(int(rng.integers(1, 400))))
            else:  # malformed commands and configuration requests to the rig
                z.put(keys.command if i % 2 else keys.config_request, b"{not json")
    row.note = f"50 000 messages in {time.monotonic() - start:.1f} s"
    time.sleep(2.0)


def _replays(stack: Stack, sid: str, row: Row) -> None:
    import zenoh

    from controller.protocol import ReplayRequest, RigKeys, encode
    from controller.protocol.transport import zenoh_config

    keys = RigKeys(RIG)
    answers: list[tuple[int, int]] = []
    lock = threading.Lock()
    with zenoh.open(zenoh_config("client", connect=[stack.router_endpoint])) as z:
        time.sleep(1.0)

        def ask() -> None:
            ok = err = 0
            request = ReplayRequest(from_seq=0, to_seq=1_000_000, session_id=sid)
            replies = z.get(
                keys.replay, payload=encode(request),
                consolidation=zenoh.ConsolidationMode.NONE, timeout=20.0,
            )  # fmt: skip
            for reply in replies:
                if reply.ok is not None:
                    ok += 1
                else:
                    err += 1
            with lock:
                answers.append((ok, err))

        threads = [threading.Thread(target=ask) for _ in range(10)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30.0)
    served = sum(1 for ok, err in answers if err == 0)
    frames = sum(ok for ok, _ in answers)
    row.note = f"10 queries for 10^6 samples: {served} served ({frames} frames), {10 - served} busy"
    time.sleep(1.0)


FAULTS: dict[str, tuple[str, Callable[[Stack, str, Row], None]]] = {
    "baseline": ("no fault (5 s session)", _baseline),
    "server-kill-9s": ("server kill -9, away ~9 s", _server_kill(8.0)),
    "server-kill-20s": (
        "server kill -9, away ~20 s (> the rig's link grace, 10 s)",
        _server_kill(16.0),
    ),
    "router-kill": ("router kill -9, back after 5 s", _router_kill),
    "controller-kill": ("controller kill -9, restarted after 2 s", _controller_kill),
    "db-locked": ("SQLite write-locked by another process for 20 s", _sqlite_locked),
    "pg-terminated": ("PostgreSQL backends terminated 3 times", _pg_terminated),
    "pg-gone": ("PostgreSQL refuses connections for 10 s", _pg_gone),
    "flood": ("50 000 valid/malformed/unknown-session messages", _flood),
    "replays": ("10 concurrent replays of 10^6 samples", _replays),
}
SQLITE_ONLY = {"db-locked"}
POSTGRES_ONLY = {"pg-terminated", "pg-gone"}


def listing() -> str:
    """One line per fault: its name (for ``--only``), the database it needs, what it does."""
    lines = []
    for name, (label, _) in FAULTS.items():
        where = (
            "SQLite only" if name in SQLITE_ONLY
            else "PostgreSQL only (--postgres)" if name in POSTGRES_ONLY
            else "SQLite and PostgreSQL"
        )  # fmt: skip
        lines.append(f"{name:<16} {label}  [{where}]")
    return "\n".join(lines)


def run_fault(stack: Stack, watch: StatusWatch, journals: JournalWatch, name: str) -> Row:
    label, fault = FAULTS[name]
    row = Row(fault=label)
    stack.ready_rig()
    sid = stack.start_session()
    time.sleep(2.0)
    with watch.window(row):
        fault(stack, sid, row)
    if stack.session(sid).get("state") == "running":
        stack.api.post(f"/api/sessions/{sid}/stop", json={"reason": "fault run over"})
    body = stack.wait(
        lambda: (b := stack.session(sid)).get("metrics") is not None and b, 90.0,
        f"session {sid} was not finalised",
    )  # fmt: skip
    time.sleep(0.5)
    own = journals.produced(sid)
    first, last = body.get("first_seq"), body.get("last_seq")
    if own is not None and own >= row.produced:
        row.produced = own
    elif not row.produced and first is not None and last is not None:
        row.produced = int(last) - int(first) + 1
    row.stored = int(body["samples_stored"])
    row.lost = max(0, row.produced - row.stored)
    row.state, row.reason = body["state"], body["reason"]
    row.audit = stack.audit(sid)
    return row


def prepare(database_url: str) -> None:
    from server.auth.service import create_user
    from server.bootstrap import ensure_reference_data
    from server.db import Database
    from server.migrate import upgrade

    upgrade(database_url)
    db = Database(database_url)
    ensure_reference_data(db)
    with db.writer() as s:
        create_user(s, "tina", PASSWORD, "therapist")
        create_user(s, "root", PASSWORD, "admin")
        s.commit()
    db.engine.dispose()


@contextlib.contextmanager
def postgres_database(url: str) -> Iterator[str]:
    from sqlalchemy import create_engine, make_url, text

    name = f"faults_{uuid.uuid4().hex[:10]}"
    admin = create_engine(make_url(url), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}" TEMPLATE template0'))
    try:
        yield make_url(url).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def run(names: list[str], database_url: str, work: Path) -> list[Row]:
    prepare(database_url)
    stack = Stack(work, database_url)
    rows: list[Row] = []
    watch: StatusWatch | None = None
    try:
        stack.start_router()
        stack.start_controller()
        stack.start_server()
        watch = StatusWatch(stack.router_endpoint)
        journals = JournalWatch(stack.journal / RIG)
        for name in names:
            started = time.monotonic()
            try:
                row = run_fault(stack, watch, journals, name)
            except Exception as exc:  # a fault run that failed is a row too
                row = Row(fault=FAULTS[name][0], note=f"run failed: {type(exc).__name__}: {exc}")
            rows.append(row)
            print(_line(row) + f"  ({time.monotonic() - started:.0f} s)", flush=True)
        journals.close()
    finally:
        if watch is not None:
            watch.close()
        stack.stop_all()
    return rows


def _line(r: Row) -> str:
    audit = ",".join(a.replace("session_", "") for a in r.audit)
    return (
        f"| {r.fault} | {r.produced} | {r.stored} | {r.lost} | {r.state} | {r.reason} | "
        f"{audit} | {r.jitter_p99_us:.0f} / {r.jitter_max_us:.0f} | {r.overruns} | {r.note} |"
    )


HEADER = (
    "| fault | produced | stored | lost | final state | reason | audit rows | "
    "jitter p99 / max (µs) | overruns | note |\n|---|---|---|---|---|---|---|---|---|---|"
)


def serve(port: int, go: str | None = None) -> int:
    """The session server for a fault run (no dashboard build: the API only); with ``go``,
    everything is imported first, then it waits for that file to exist."""
    import uvicorn

    import server.bridge.service  # noqa: F401  (imported before the go)
    from server.app import create_app
    from server.settings import Settings

    app = create_app(Settings().checked())  # routers imported; the bridge starts with it
    if go is not None:
        Path(f"{go}.parked").touch()
        while not Path(go).exists():
            time.sleep(0.05)
    uvicorn.run(app, host="127.0.0.1", port=port, log_level="warning")
    return 0


def router(listen: str, go: str | None = None) -> int:
    """A Zenoh router (as ``rehab router``), imported first, opened once ``go`` exists."""
    import zenoh

    from controller.protocol.transport import zenoh_config

    if go is not None:
        Path(f"{go}.parked").touch()
        while not Path(go).exists():
            time.sleep(0.05)
    with zenoh.open(zenoh_config("router", listen=[listen])):
        print(f"zenoh router listening on {listen}", flush=True)
        while True:
            time.sleep(3600)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.faults", description=__doc__)
    sub = parser.add_subparsers(dest="command")
    s = sub.add_parser("serve", help="(internal) the server process of a run")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--go", default=None)
    r = sub.add_parser("router", help="(internal) the router process of a run")
    r.add_argument("--listen", required=True)
    r.add_argument("--go", default=None)
    parser.add_argument("--only", nargs="*", metavar="NAME", help="these faults only (--list)")
    parser.add_argument("--postgres", default=None, help="PostgreSQL server URL (own database)")
    parser.add_argument("--json", default=None, help="also write the rows as JSON here")
    parser.add_argument("--postgres-only", action="store_true", help="skip the SQLite run")
    parser.add_argument("--work", default=None, help="keep the processes' logs in this folder")
    parser.add_argument("--list", action="store_true", help="list the faults and exit")
    args = parser.parse_args(argv)
    if args.list:
        print(listing())
        return 0
    unknown = sorted(set(args.only or ()) - set(FAULTS))
    if unknown:
        parser.error(f"unknown fault {', '.join(unknown)}; the faults are {', '.join(FAULTS)}")
    needs_pg = sorted(set(args.only or ()) & POSTGRES_ONLY)
    if (needs_pg or args.postgres_only) and not args.postgres:
        parser.error(f"{', '.join(needs_pg) or '--postgres-only'} need --postgres URL")
    if args.command == "serve":
        return serve(args.port, args.go)
    if args.command == "router":
        return router(args.listen, args.go)
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="rehab-faults-") as scratch:
        tmp = args.work or scratch
        Path(tmp).mkdir(parents=True, exist_ok=True)
        names = [n for n in (args.only or FAULTS) if n not in POSTGRES_ONLY]
        if names and not args.postgres_only:
            print(f"SQLite: {len(names)} faults\n{HEADER}", flush=True)
            rows += run(names, f"sqlite:///{Path(tmp) / 'faults.db'}", Path(tmp))
        if args.postgres:
            pg = [n for n in (args.only or FAULTS) if n not in SQLITE_ONLY]
            print(f"\nPostgreSQL: {len(pg)} faults\n{HEADER}", flush=True)
            pg_work = Path(tmp) / "pg"
            pg_work.mkdir()
            with postgres_database(args.postgres) as url:
                rows += run(pg, url, pg_work)
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for r in rows], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
