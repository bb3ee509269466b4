"""``rehab demo``: the whole product on one machine, with embedded defaults.

A simulated rig's controller (a separate process, Zenoh on loopback), the session server on
a SQLite file under ``var/``, demo users and patients. With ``--duration`` it also drives
one session through the API as a therapist would, prints its metrics and exits.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx
from pydantic import SecretStr

DEMO_USERS = (
    ("therapist", "therapist", "Theo Therapist"),
    ("engineer", "engineer", "Erin Engineer"),
    ("admin", "admin", "Ada Admin"),
)
DEMO_PASSWORD = "rehab-demo-password"
#: Demo patients: code, name, affected side, diagnosis. Their stage and ``a_h`` now are
#: those of their last seeded session (:data:`DEMO_HISTORY`).
DEMO_PATIENTS = (
    ("P-001", "Alex Morgan", "right", "ischaemic stroke, 3 weeks"),
    ("P-002", "Sam Rivera", "left", "haemorrhagic stroke, 4 months"),
    ("P-003", "Jo Chen", "right", "ischaemic stroke, 9 months"),
    ("P-004", "Kim Osei", "left", "ischaemic stroke, 6 weeks"),
)


@dataclass(frozen=True)
class DemoSession:
    """One seeded past session: the simulated patient model, the stage in force and the
    patient's own ``a_h`` (m; ``None``: the stage's) — the parameters it ran with."""

    model: str
    stage: str
    a_h: float | None = None


#: Past sessions per demo patient, oldest first: a believable progression (the free band
#: widens from stage to stage), the last ones with the parameters in force today, so the
#: recommendation reads them: P-001 keep at 0 (robot-dominant), P-002 keep (almost 80 % in
#: H-DR), P-003 widen, P-004 narrow (just moved up, rarely in the free band yet).
DEMO_HISTORY: dict[str, tuple[DemoSession, ...]] = {
    "P-001": (
        DemoSession("passive", "S1"),
        DemoSession("passive", "S1"),
        DemoSession("intent", "S1"),
    ),
    "P-002": (
        DemoSession("tremor", "S2"),
        DemoSession("tremor", "S2", 0.015),
        DemoSession("tremor", "S3"),
        DemoSession("tremor", "S3"),
        DemoSession("tremor", "S3"),
    ),
    "P-003": (
        DemoSession("intent", "S4"),
        DemoSession("fatigue", "S4", 0.04),
        DemoSession("intent", "S4", 0.045),
        DemoSession("intent", "S5"),
        DemoSession("fatigue", "S5"),
        DemoSession("intent", "S5"),
    ),
    "P-004": (
        DemoSession("passive", "S1"),
        DemoSession("intent", "S1"),
        DemoSession("intent", "S2"),
    ),
}
#: Simulated length of each seeded session (s at 1 kHz): a short exercise block, as long as
#: the shortest session the recommendation counts (``progress.MIN_SESSION_S``).
DEMO_SESSION_S = 60.0
DEMO_RIG = "rig-1"
#: The demo's second rig: the same product through the hardware path (CiA 402 drives on a
#: CAN bus over loopback UDP, a Net F/T on loopback: the hardware-in-the-loop bench, in a
#: process of its own).
HIL_RIG = "rig-2"
HIL_RIG_FILE = (
    Path(__file__).resolve().parent.parent / "controller/hardware/examples/hil-two-link.toml"
)
#: ``sessions.reason`` of the seeded sessions (so they can be told from recorded ones).
DEMO_REASON = "demo history, simulated"
#: Days between seeded sessions.
DEMO_DAYS_APART = 3


def _stage_values(code: str, a_h: float | None) -> dict[str, Any]:
    """The region parameters of stage ``code`` with the patient's ``a_h`` (when set), as
    :func:`server.patients.service.effective_params` merges them."""
    from controller.law.presets import STAGE_PRESETS
    from server.bootstrap import STAGE_FIELDS

    preset = next(p for p in STAGE_PRESETS if p.code == code)
    values = {k: v for k, v in preset.params.to_dict().items() if k in STAGE_FIELDS}
    if a_h is not None:
        values["a_h"] = a_h
    return values


def _change_reason(before: DemoSession, after: DemoSession, a_h_before: float) -> str:
    a_h_after = float(_stage_values(after.stage, after.a_h)["a_h"])
    move = "widened" if a_h_after > a_h_before else "narrowed"
    where = f"stage {before.stage} → {after.stage}" if after.stage != before.stage else "same stage"
    return (
        f"{move} a_h {a_h_before * 100:.1f} → {a_h_after * 100:.1f} cm ({where}): the hand "
        "stayed calm near the path in the last sessions (demo history)"
    )


def seed(database_url: str) -> None:
    """Demo users and patients (idempotent). A new demo patient gets the stage and ``a_h``
    of its last seeded session, and an audit trail of the parameter changes its history
    implies (created before the first session, each change the day before the session that
    first ran with it)."""
    from datetime import timedelta

    from sqlalchemy import select

    from server.audit.service import record
    from server.auth.models import User
    from server.auth.service import create_user
    from server.bootstrap import ensure_reference_data
    from server.db import Database, utcnow
    from server.patients.models import Patient
    from server.stages.models import Stage

    db = Database(database_url)
    ensure_reference_data(db)
    with db.sessions() as session:
        for username, role, name in DEMO_USERS:
            if session.scalar(select(User).where(User.username == username)) is None:
                create_user(session, username, DEMO_PASSWORD, role, full_name=name)
        therapist = session.scalar(select(User).where(User.username == "therapist"))
        stages = {s.code: s.id for s in session.scalars(select(Stage))}
        now = utcnow()
        for code, name, side, diagnosis in DEMO_PATIENTS:
            if session.scalar(select(Patient).where(Patient.code == code)) is not None:
                continue
            history = DEMO_HISTORY[code]
            first, last = history[0], history[-1]
            patient = Patient(
                code=code, name=name, stage_id=stages[first.stage], a_h=first.a_h,
                affected_side=side, diagnosis=diagnosis,
            )  # fmt: skip
            session.add(patient)
            session.flush()
            created = record(
                session, therapist, "patient_created", entity="patient", entity_id=patient.id,
                new={"code": code, "name": name, "stage_id": stages[first.stage], "a_h": first.a_h},
            )  # fmt: skip
            created.at = _started(now, len(history), 0) - timedelta(days=1)
            for i in range(1, len(history)):
                before, after = history[i - 1], history[i]
                if (before.stage, before.a_h) == (after.stage, after.a_h):
                    continue
                old: dict[str, Any] = {"a_h": before.a_h}
                new: dict[str, Any] = {"a_h": after.a_h}
                if after.stage != before.stage:
                    old["stage_id"], new["stage_id"] = stages[before.stage], stages[after.stage]
                a_h_before = float(_stage_values(before.stage, before.a_h)["a_h"])
                entry = record(
                    session, therapist, "parameter_changed", entity="patient",
                    entity_id=patient.id, old=old, new=new,
                    reason=_change_reason(before, after, a_h_before),
                )  # fmt: skip
                entry.at = _started(now, len(history), i) - timedelta(days=1)
            patient.stage_id, patient.a_h = stages[last.stage], last.a_h
        session.commit()
    db.engine.dispose()


def _started(now: Any, count: int, index: int) -> Any:
    """When seeded session ``index`` of ``count`` started: every few days, the last one
    :data:`DEMO_DAYS_APART` days ago, each at 10:00 UTC-ish (``now`` less whole days)."""
    from datetime import timedelta

    return now - timedelta(days=DEMO_DAYS_APART * (count - index), hours=2)


def simulated_samples(
    patient: str,
    a_h: float,
    seconds: float,
    *,
    seed: int = 0,
    first_seq: int = 0,
    params: Any = None,
    exercise: Any = None,
) -> Any:
    """Telemetry (``SAMPLE_DTYPE``) of a simulated session: the compiled simulator with the
    named patient model, as a rig would have recorded it. ``params`` (``LawParams``, its
    ``a_h`` replaced by ``a_h`` m) default to the simulator's; ``exercise`` (an
    ``Exercise``) to the simulator's default circle.

    The demo's history was recorded on a rig whose joint friction was not yet identified:
    the law without the friction feed-forward (``friction=None``), so the hand lags the
    path by a centimetre or two and the bands, the stops and the recommendations have
    something to show (with friction compensated the simulated patients all stay within
    0.6 cm of the path, inside every stage's free band)."""
    import numpy as np

    from controller.law.presets import SIM_DEFAULT
    from controller.paths.trajectories import Circle
    from controller.protocol import telemetry as tm
    from controller.sim import loop as L
    from controller.sim.patients import make_patient
    from controller.sim.scenarios import simulate

    law = (params if params is not None else SIM_DEFAULT).replace(a_h=a_h)
    path = exercise.path() if exercise is not None else Circle()
    result = simulate(
        law, path, make_patient(patient), duration=seconds, seed=seed, name=patient, friction=None
    )
    log = result.log
    s = np.zeros(log.shape[0], dtype=tm.SAMPLE_DTYPE)
    s["seq"] = first_seq + np.arange(log.shape[0])
    s["t"] = log[:, L.C_T]
    s["q"] = log[:, L.C_Q : L.C_Q + 2]
    s["qd"] = log[:, L.C_QD : L.C_QD + 2]
    s["x"] = log[:, L.C_X : L.C_X + 2]
    s["x_des"] = log[:, L.C_XS : L.C_XS + 2]
    s["f_h"] = log[:, L.C_FM : L.C_FM + 2]
    s["f_allowed"] = log[:, L.C_FA : L.C_FA + 2]
    s["tau"] = log[:, L.C_TAU : L.C_TAU + 2]
    s["region"] = log[:, L.C_REGION]
    s["sector"] = log[:, L.C_SECTOR]
    s["k_p"] = log[:, L.C_KAPPA]
    s["w"] = log[:, L.C_W]
    s["flags"] = tm.FLAG_SESSION
    return s


def demo_session_id(code: str, index: int) -> str:
    """The id of seeded session ``index`` (0-based) of patient ``code``: a UUID like every
    session id (the API refuses others), the same on every machine."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"rehab-demo/{code}/{index + 1}"))


def patients_to_seed(database_url: str) -> list[str]:
    """Codes of the demo patients that exist and have no session yet (oldest first)."""
    from sqlalchemy import select

    from server.db import Database
    from server.patients.models import Patient
    from server.sessions.models import TherapySession

    db = Database(database_url)
    try:
        with db.sessions() as session:
            out = []
            for code in DEMO_HISTORY:
                patient = session.scalar(select(Patient).where(Patient.code == code))
                if patient is None:
                    continue
                has = session.scalar(
                    select(TherapySession.id).where(TherapySession.patient_id == patient.id)
                )
                if has is None:
                    out.append(code)
            return out
    finally:
        db.engine.dispose()


Progress = Callable[[str], None]


def seed_history(
    database_url: str, codes: Sequence[str] | None = None, progress: Progress | None = None
) -> int:
    """Past sessions of the demo patients ``codes`` (default: :func:`patients_to_seed`),
    made by the simulator with the parameters of :data:`DEMO_HISTORY` and stored and
    finalised exactly as recorded ones (chunks, metrics). Each patient's sessions are
    simulated first, then written in one short transaction (a running server keeps
    writing meanwhile). ``progress`` gets one line per session. Returns how many sessions
    were added."""
    from datetime import timedelta

    from sqlalchemy import select

    from controller.law import LawParams
    from controller.protocol import Exercise
    from server.bridge.ingest import runs
    from server.db import Database, utcnow
    from server.patients.models import Patient
    from server.rigs.models import Rig
    from server.sessions.models import SessionState, TelemetryChunk, TherapySession
    from server.sessions.service import finalise_session
    from server.sessions.store import CODEC, encode_chunk, summarise

    todo = list(patients_to_seed(database_url) if codes is None else codes)
    total = sum(len(DEMO_HISTORY[c]) for c in todo)
    exercise = Exercise(duration=DEMO_SESSION_S)
    db = Database(database_url)
    added = 0
    try:
        now = utcnow()
        for p_index, code in enumerate(todo):
            history = DEMO_HISTORY[code]
            simulated = []
            for i, entry in enumerate(history):
                values = _stage_values(entry.stage, entry.a_h)
                params = LawParams(**values)
                if progress is not None:
                    progress(
                        f"seeding demo data: patient {p_index + 1}/{len(todo)} ({code}), "
                        f"session {added + i + 1}/{total} — stage {entry.stage}, a_h "
                        f"{params.a_h * 100:.1f} cm, {DEMO_SESSION_S:g} s simulated"
                    )
                seq0 = (list(DEMO_HISTORY).index(code) * 100 + i) * 1_000_000  # disjoint
                samples = simulated_samples(
                    entry.model, params.a_h, DEMO_SESSION_S, seed=i, first_seq=seq0,
                    params=params, exercise=exercise,
                )  # fmt: skip
                simulated.append((i, values, samples))
            # One short writer transaction per session (its chunks and metrics): a running
            # server's writers never wait out the busy timeout ("database is locked").
            for i, values, samples in simulated:
                with db.writer() as session:
                    if session.get(Rig, DEMO_RIG) is None:
                        session.add(Rig(id=DEMO_RIG, name="demo rig (simulated)"))
                    patient = session.scalar(select(Patient).where(Patient.code == code))
                    if patient is None:
                        break
                    started = _started(now, len(history), i)
                    row = TherapySession(
                        id=demo_session_id(code, i),
                        patient_id=patient.id,
                        rig_id=DEMO_RIG,
                        exercise=exercise.model_dump(),
                        params=LawParams(**values).to_dict(),
                        state=SessionState.COMPLETED.value,
                        reason=DEMO_REASON,
                        created_at=started,
                        started_at=started,
                        ended_at=started + timedelta(seconds=DEMO_SESSION_S),
                        first_seq=int(samples["seq"][0]),
                        last_seq=int(samples["seq"][-1]),
                        created_by="therapist",
                    )
                    session.add(row)
                    session.flush()  # the session row before its chunks (foreign key)
                    for lo, hi in runs(samples["seq"]):
                        for start in range(lo, hi, 1000):
                            chunk = samples[start : min(hi, start + 1000)]
                            data, t0, t1 = encode_chunk(chunk)
                            session.add(
                                TelemetryChunk(
                                    session_id=row.id, first_seq=int(chunk["seq"][0]),
                                    last_seq=int(chunk["seq"][-1]), n=int(chunk.size), t0=t0,
                                    t1=t1, codec=CODEC, data=data, summary=summarise(chunk),
                                )
                            )  # fmt: skip
                    session.flush()
                    finalise_session(session, row.id)
                    row.state = SessionState.COMPLETED.value
                    session.commit()
                added += 1
    finally:
        db.engine.dispose()
    return added


def _demo_pki(root: Path) -> Path:
    """A throw-away CA with the demo's server, rig-1 and rig-2, new on every run (not for
    clinics)."""
    import shutil

    from controller.protocol.pki import Pki

    shutil.rmtree(root, ignore_errors=True)
    pki = Pki(root)
    pki.init(clinic="rehab demo (throw-away)", days=2)
    for name in ("server", DEMO_RIG, HIL_RIG):
        pki.issue(name, days=2)
    return pki.root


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
        end = time.monotonic() + 120.0  # a rig started just now compiles its loop first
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


#: Periodic lines of ``rehab controller`` (its start line and its 5-s status): kept in
#: ``var/controller.log``, not on the demo's console.
_CONTROLLER_CHATTER = re.compile(r"^(rig \S+: simulated, |\s+\S+\s+seq\s+\d+\s)")


def _relay_controller(stream: IO[str], log_path: Path, prefix: str = "controller") -> None:
    """Copy the controller's output to ``log_path``; echo to stderr what is not periodic
    status (errors, warnings, tracebacks), prefixed ``prefix:``."""
    with log_path.open("a", encoding="utf-8") as log:
        for line in stream:
            log.write(line)
            log.flush()
            if not _CONTROLLER_CHATTER.match(line):
                print(f"{prefix}: {line.rstrip()}", file=sys.stderr, flush=True)


def _start_seeder(database_url: str, codes: Sequence[str]) -> subprocess.Popen[str]:
    """``python -m server.demo``: the past sessions of ``codes`` simulated in a process of
    their own (the simulator's compile and run never hold the server's interpreter)."""
    return subprocess.Popen(
        [sys.executable, "-m", "server.demo", database_url, *codes],
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        text=True,
    )


def run(
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    rig_port: int = 7447,
    duration: float | None = None,
    var: Path = Path("var"),
    hil: bool = True,
) -> int:
    """Start the controllers and the server; serve until Ctrl-C (or drive one session).

    ``hil``: rig-2 runs too, through the hardware path on the simulated devices of the
    hardware-in-the-loop bench (``--no-hil`` leaves it out on a slow machine).

    The demo history is simulated in the background while the server starts (its progress
    printed line by line); the rig's controller starts when it is done, so the seeding's
    load never stalls the rig's loop into a watchdog stop. With ``duration`` the session is
    driven after both. SIGTERM ends the demo as Ctrl-C does: its children end with it."""
    import signal

    def _terminate(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    began = time.monotonic()
    print("rehab demo: preparing the demo database and sign-ins …", flush=True)
    import uvicorn

    from server.app import create_app
    from server.migrate import upgrade
    from server.settings import DEMO_SECRET, Settings

    var.mkdir(parents=True, exist_ok=True)
    database_url = f"sqlite:///{(var / 'demo.db').resolve()}"
    upgrade(database_url)
    seed(database_url)
    todo = patients_to_seed(database_url)
    seeder = _start_seeder(database_url, todo) if todo else None
    # The bus runs on mutual TLS: say so in the endpoint itself (tls/…, not tcp/…).
    endpoint = f"tls/127.0.0.1:{rig_port}"
    pki_dir = _demo_pki(var / "pki-demo")
    controller_log = (var / "controller.log").resolve()
    argv = [
        sys.executable,
        "-m",
        "server.cli",
        "controller",
        "--sim",
        "--rig",
        DEMO_RIG,
        "--listen",
        endpoint,
        "--patient",
        "tremor",
        "--journal",
        str(var / "journal"),
        "--overrun-streak",  # the demo shares a desktop machine: tolerate hiccups
        "200",
        "--watchdog",  # a simulated rig: a 2 s stall of a busy desktop is not a fault
        "2",
        "--pki",
        str(pki_dir),
    ]
    hil_endpoint = f"tls/127.0.0.1:{rig_port + 1}"
    hil_log = (var / "controller-rig-2.log").resolve()
    hil_argv = [
        sys.executable,
        "-m",
        "server.cli",
        "controller",
        "--hardware",
        str(HIL_RIG_FILE),
        "--simulate-hardware",
        "--listen",
        hil_endpoint,
        "--patient",
        "intent",
        "--journal",
        str(var / "journal"),
        "--overrun-streak",
        "200",
        "--pki",
        str(pki_dir),
    ]
    hil_rig = _Rig(hil_argv, hil_log, prefix=f"controller {HIL_RIG}")
    rig = _Rig(argv, controller_log, [hil_rig] if hil else [])
    if seeder is None:
        rig.start()
    settings = Settings(
        database_url=database_url,
        demo=True,
        secret_key=SecretStr(DEMO_SECRET),
        zenoh_connect=[endpoint, hil_endpoint] if hil else [endpoint],
        pki_dir=str(pki_dir),
        host=host,
        port=port,
    )
    app = create_app(settings)
    server = uvicorn.Server(
        uvicorn.Config(app, host=host, port=port, log_level="warning", ws_per_message_deflate=False)
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://{host}:{port}"
    try:
        _wait(f"{base}/healthz", timeout=120.0)
        up = time.monotonic() - began
        print(f"\nrehab demo is running — the dashboard: {base}/  (up in {up:.0f} s)")
        print(f"  sign in as therapist / engineer / admin, password: {DEMO_PASSWORD}")
        print(f"  API documentation: {base}/docs and {base}/redoc")
        print(
            f"  simulated rig '{DEMO_RIG}' on {endpoint} (mutual TLS + access control, "
            f"throw-away CA in {pki_dir}); its log: {controller_log}"
            + ("; it starts when the demo data is ready" if seeder is not None else "")
        )
        if hil:
            print(
                f"  rig '{HIL_RIG}' through the hardware path on {hil_endpoint}: CiA 402 drives "
                f"on a virtual CAN bus and a Net F/T on loopback, simulated (the rig file "
                f"{HIL_RIG_FILE.name}); its log: {hil_log}"
            )
        print(f"  data: {database_url} (demo mode: not for patient data)")
        if seeder is not None:
            n = sum(len(DEMO_HISTORY[c]) for c in todo)
            print(
                f"  first start: {n} past sessions of {len(todo)} demo patients are being "
                "simulated in the background (progress below); each patient's history and "
                "progress appear when theirs is done"
            )
            threading.Thread(
                target=_report_seeder, args=(seeder, base, began, rig), daemon=True
            ).start()
        print("  Ctrl-C stops the demo\n", flush=True)
        if duration is not None:
            if seeder is not None:
                try:
                    if seeder.wait(timeout=600.0) != 0:
                        raise RuntimeError("simulating the demo history failed (see above)")
                except subprocess.TimeoutExpired:
                    raise RuntimeError("simulating the demo history took over 600 s") from None
            rig.started.wait(timeout=60.0)
            body = drive_session(base, DEMO_RIG, duration)
            m = body["metrics"]
            tf = "  ".join(f"{k} {v * 100:.1f}%" for k, v in m["time_fraction"].items())
            print(f"session {body['id']} on {DEMO_RIG} for {body['patient_code']}: {body['state']}")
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
        for child in (seeder, *rig.stop()):
            if child is None or child.poll() is not None:
                continue
            child.terminate()
            try:
                child.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                child.kill()
        from server.insight import worker

        worker.shutdown()  # the what-if worker and the resource tracker end with the demo


class _Rig:
    """The demo rig's controller process: started once (now, or when the seeding is done),
    never after :meth:`stop`."""

    def __init__(
        self,
        argv: list[str],
        log_path: Path,
        also: list[_Rig] | None = None,
        prefix: str = "controller",
    ) -> None:
        self.argv, self.log_path, self.prefix = argv, log_path, prefix
        self.also = also or []  # rigs started and stopped with this one
        self.process: subprocess.Popen[str] | None = None
        self.started = threading.Event()
        self._lock = threading.Lock()
        self.stopping = False

    def start(self) -> None:
        with self._lock:
            if self.stopping or self.process is not None:
                return
            self.process = subprocess.Popen(
                self.argv,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        assert self.process.stdout is not None
        threading.Thread(
            target=_relay_controller,
            args=(self.process.stdout, self.log_path, self.prefix),
            daemon=True,
        ).start()
        for other in self.also:
            other.start()
        self.started.set()

    def stop(self) -> list[subprocess.Popen[str] | None]:
        """No start from now on; the processes to end (this rig's and its companions'), as
        far as they started."""
        with self._lock:
            self.stopping = True
            mine = self.process
        return [mine, *(p for other in self.also for p in other.stop())]


def _report_seeder(seeder: subprocess.Popen[str], base: str, began: float, rig: _Rig) -> None:
    """One line when the background seeding ends: done (with the dashboard's address) or
    failed; then the rig starts."""
    code = seeder.wait()
    if code == 0:
        print(
            f"rehab demo: demo data ready ({time.monotonic() - began:.0f} s after start) — "
            f"the dashboard: {base}/",
            flush=True,
        )
    elif code > 0:
        print(f"rehab demo: simulating the demo history failed (exit {code})", file=sys.stderr)
    if not rig.stopping:
        print(f"rehab demo: starting the simulated rig '{DEMO_RIG}'", flush=True)
        rig.start()


def _seed_main(argv: Sequence[str]) -> int:
    """``python -m server.demo DATABASE_URL CODE…``: :func:`seed_history` of those patients
    with a progress line per session (what ``rehab demo`` runs in the background)."""
    if not argv:
        print("usage: python -m server.demo DATABASE_URL [PATIENT_CODE ...]", file=sys.stderr)
        return 2
    with contextlib.suppress(OSError):
        os.nice(10)  # background work: the rig's controller and the server come first
    try:
        seed_history(argv[0], argv[1:] or None, progress=lambda line: print(line, flush=True))
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(_seed_main(sys.argv[1:]))
