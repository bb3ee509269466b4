"""``rehab demo`` from a fresh folder: the controller, the server and one session — and the
same again on the data the first run left."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.runtime.conftest import free_port

pytestmark = pytest.mark.slow


def _demo(folder: Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "server.cli", "demo", "--duration", "3",
               "--port", str(free_port()), "--rig-port", str(free_port())]  # fmt: skip
    # bounded, with room for a shared machine: the first start simulates the demo history
    # (17 sessions) before it drives its session
    return subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=600)


def test_demo_runs_a_session_end_to_end_and_again_on_its_own_data(tmp_path: Path) -> None:
    first = _demo(tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "rehab demo is running" in first.stdout
    # progress while the history is simulated; the bus named as it runs (TLS); the
    # controller's periodic status kept off the console (it goes to var/controller.log)
    assert "seeding demo data: patient 1/" in first.stdout
    assert "tls/127.0.0.1:" in first.stdout and "tcp/" not in first.stdout + first.stderr
    assert " seq " not in first.stdout + first.stderr
    assert (tmp_path / "var" / "controller.log").exists()
    assert "0 missing" in first.stdout
    # the rig starts once the history is stored (its load never trips the rig's watchdog),
    # and the seeding's writes never lock the server out
    out = first.stdout
    assert out.index("demo data ready") < out.index("starting the simulated rig 'rig-1'")
    assert "database is locked" not in first.stdout + first.stderr
    rig_1 = [x for x in (first.stdout + first.stderr).splitlines() if "controller rig-2:" not in x]
    assert "watchdog" not in "\n".join(rig_1)
    # rig-2 runs through the hardware path: CANopen drives and a Net F/T, simulated
    assert "rig 'rig-2' through the hardware path" in out
    assert "hil-two-link.toml (HIL bench" in (tmp_path / "var" / "controller-rig-2.log").read_text()
    assert (tmp_path / "var" / "demo.db").exists()
    again = _demo(tmp_path)  # the rig is remembered as seen: it must be waited for anyway
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 missing" in again.stdout


def test_demo_history_is_simulated_stored_and_finalised_once(tmp_path: Path) -> None:
    from sqlalchemy import select

    from server.audit.models import AuditEntry
    from server.db import Database
    from server.demo import DEMO_HISTORY, DEMO_SESSION_S, seed, seed_history
    from server.migrate import upgrade
    from server.patients.models import Patient
    from server.patients.service import effective_params
    from server.sessions.models import TherapySession
    from server.sessions.service import load_samples, recommendation

    url = f"sqlite:///{tmp_path / 'demo.db'}"
    upgrade(url)
    seed(url)
    expected = sum(len(h) for h in DEMO_HISTORY.values())
    lines: list[str] = []
    assert seed_history(url, progress=lines.append) == expected
    assert len(lines) == expected and f"session {expected}/{expected}" in lines[-1]
    assert seed_history(url) == 0  # a second start adds nothing
    db = Database(url)
    with db.sessions() as session:
        rows = list(session.scalars(select(TherapySession)))
        assert len(rows) == expected
        for row in rows:
            assert row.state == "completed" and row.metrics is not None
            assert row.metrics["missing_samples"] == 0
            assert row.samples_stored == round(DEMO_SESSION_S * 1000)
            samples = load_samples(session, row.id)
            assert samples.size == row.samples_stored
            assert row.metrics["rms_error_m"] > 0.0
        stages = {row.patient.stage_id for row in rows}
        assert len(stages) == len(DEMO_HISTORY)  # patients at different stages now

        changes_seen: set[str] = set()
        for patient in session.scalars(select(Patient)):
            history = list(
                session.scalars(
                    select(TherapySession)
                    .where(TherapySession.patient_id == patient.id)
                    .order_by(TherapySession.started_at)
                )
            )
            in_force = effective_params(patient)
            # the last session ran with the parameters in force today, the earlier ones
            # with a free band no wider (a progression, never a jump back)
            assert history[-1].params == in_force.to_dict(), patient.code
            bands = [row.params["a_h"] for row in history]
            assert bands == sorted(bands), (patient.code, bands)
            # every change between sessions is in the audit trail, before the session
            changes = list(
                session.scalars(
                    select(AuditEntry)
                    .where(AuditEntry.action == "parameter_changed")
                    .where(AuditEntry.entity_id == str(patient.id))
                    .order_by(AuditEntry.at)
                )
            )
            moved = [
                i for i in range(1, len(history)) if history[i].params != history[i - 1].params
            ]
            assert len(changes) == len(moved), patient.code
            # each patient's seeded history is long enough for a recommendation in words
            # (seeded sessions shorter than a minute all read "not enough sessions")
            _, rec, _ = recommendation(session, patient)
            assert "not enough sessions" not in rec["reason"], (patient.code, rec["reason"])
            changes_seen.add(rec["change"])
            for entry, i in zip(changes, moved, strict=True):
                before, after = history[i - 1].started_at, history[i].started_at
                assert before is not None and after is not None
                assert before < entry.at < after
                assert entry.reason
        assert changes_seen == {"keep", "widen", "narrow"}  # the demo shows all three
    db.engine.dispose()


def _children(pid: int) -> set[int]:
    """Every living descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(stat.parent.name)] = int(fields[1])
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for child, ppid in parents.items():
            if ppid == parent and child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_sigterm_ends_the_demo_and_every_child_it_started(tmp_path: Path) -> None:
    """On its first start the demo has a seeder, the server's what-if worker and
    multiprocessing's resource tracker as children (the rig starts after the seeding);
    SIGTERM ends the demo and all of them."""
    import signal
    import time

    command = [sys.executable, "-m", "server.cli", "demo",
               "--port", str(free_port()), "--rig-port", str(free_port())]  # fmt: skip
    demo = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, text=True)
    try:
        assert demo.stdout is not None
        for line in demo.stdout:
            if "rehab demo is running" in line:
                break
        children: set[int] = set()
        end = time.monotonic() + 120.0
        while len(children) < 3 and time.monotonic() < end:  # seeder, worker, tracker
            children |= _children(demo.pid)
            time.sleep(0.2)
        assert len(children) >= 3, children  # the path: the children exist
        demo.send_signal(signal.SIGTERM)
        assert demo.wait(timeout=120) == 0
        end = time.monotonic() + 30.0
        while any(_alive(c) for c in children) and time.monotonic() < end:
            time.sleep(0.2)
        left = {c: Path(f"/proc/{c}/cmdline").read_bytes()[:120] for c in children if _alive(c)}
        assert left == {}, left
    finally:
        if demo.poll() is None:
            demo.kill()
        for pid in children:  # leave nothing behind for the next test
            if _alive(pid):
                subprocess.run(["kill", "-9", str(pid)], check=False)
