"""Server CPU of the live 3D view, with the ingest of 20 rigs × 1 kHz running beside it.

This process is the server only (uvicorn, the Zenoh bridge writing to SQLite, the viewer
relay and its viser servers). Beside it, in their own processes: five simulated rigs
(``rig-0`` … ``rig-4``, 1 kHz loops publishing frames and the 50 Hz latest state, each
running a session so that the watched hands move as in therapy), the ingest publisher of
:mod:`server.ingest_bench` (``seed_sessions``, ``publish``: 20 more rigs × 1 kHz of recorded
telemetry into running sessions, for the whole run) and one headless Chromium that opens and
closes a browser context per viewer as each phase asks. Phases: no browser, one and three
browsers on ``rig-0``, one browser on each of the five rigs. Per phase: the server's CPU
(process time over wall time, 100 % = one core), the stored samples per second against
those offered (20 000, and 1 000 per session of the five rigs), the worst ingest lag and its
growth (last minus first reading of the phase), the viewers connected and the scene updates
per second.

In a clinic the browsers run on the therapists' tablets, not on the server; here they share
its two cores, drawing WebGL in software (SwiftShader). So Chromium runs at the lowest CPU
priority (nice 19, inherited by all its processes and threads): it gets mostly what the
server leaves, as a separate machine would take nothing from it. It is not a separate
machine: five pages keep dozens of Chromium threads runnable (SwiftShader's among them),
whose small weights still add up against the server's. Its CPU, and that of the simulated rigs and
the ingest publisher (stand-ins for other machines too), is reported apart from the
server's (``browser_cpu_percent``, ``rigs_cpu_percent``, ``publisher_cpu_percent``: the
process and all its children, from ``/proc``). Before, at normal priority, five software-
rendering browsers took the cores from the server and its ingest lag grew to 5 s.

Every wait is bounded: the pages of a phase are opened one at a time, all within ``--setup-s``;
a phase whose browsers are not all watching by then is measured with those that are and says
so (``viewers`` n of m, and how long the connecting took), and the run goes on. On a quiet
machine a page connects in seconds; on a loaded 2-core one it can take minutes.

    nice -n 10 .venv/bin/python benchmarks/viewer_cpu.py --seconds 10
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RIGS = [f"rig-{i}" for i in range(5)]
INGEST_RIGS = 20
PHASES: list[tuple[str, list[str]]] = [
    ("no browser", []),
    ("1 browser, 1 rig", RIGS[:1]),
    ("3 browsers, 1 rig", RIGS[:1] * 3),
    ("1 browser on each of 5 rigs", RIGS),
]


def _rigs(endpoint: str, journal: str, stop: Any, ready: Any) -> None:
    from controller.law.presets import SIM_DEFAULT
    from controller.runtime.core import RuntimeLimits
    from controller.runtime.node import RigNode, simulated_rig

    nodes = [
        RigNode(
            rig,
            simulated_rig("tremor", seed=k),
            params=SIM_DEFAULT.replace(a_h=0.03),
            limits=RuntimeLimits(overrun_streak=1_000_000, watchdog_s=5.0),  # not real-time
            connect=[endpoint],
            journal_dir=Path(journal) / rig,
        ).start()
        for k, rig in enumerate(RIGS)
    ]
    ready.set()
    stop.wait()
    for node in nodes:
        node.stop()


def _lowest_priority() -> None:
    """This process and all it starts at nice 19 (not ``SCHED_IDLE``: on the shared machine
    that left the pages no CPU at all, and three of them did not connect in 180 s)."""
    os.nice(19)


def _browser(url: str, password: str, conn: Any) -> None:
    """One Chromium for the whole run; ``("watch", rigs)`` opens a signed-in context per rig
    (a separate, foreground page each), ``("close", None)`` closes them, ``("quit", None)``."""
    from tests.browser import chromium

    _lowest_priority()  # a tablet's work, not the server's (see the module's docstring)
    with chromium() as browser:
        contexts: list[Any] = []
        conn.send(("up", 0))
        while True:
            command, rigs = conn.recv()
            try:
                if command == "watch":
                    for rig in rigs:
                        context = browser.new_context(
                            base_url=url, viewport={"width": 800, "height": 560}
                        )
                        contexts.append(context)
                        context.request.post(
                            "/api/auth/login", data={"username": "tina", "password": password}
                        )
                        context.new_page().goto(
                            f"/viewer/{rig}/", wait_until="commit", timeout=60_000
                        )
                elif command == "close":
                    for context in contexts:
                        context.close()
                    contexts = []
                else:
                    return
                conn.send(("ok", len(contexts)))
            except Exception as exc:  # report it; the run goes on without this viewer
                conn.send(("error", f"{type(exc).__name__}: {exc}"[:300]))


def _start_sessions(app: Any, server: Any, base: str) -> int:
    """A session on each of ``RIGS`` (a patient each), so that the watched hands move as in
    therapy (an idle hand at rest sends the browser next to nothing); how many started."""
    from tests.viewer.stack import Stack

    s = Stack(app=app, url=base, rigs={}, server=server)
    started = 0
    with s.sign_in("tina") as client:
        for k, rig in enumerate(RIGS):
            try:
                s.start_session(client, f"P-CPU{k}", f"Cpu Bench {k}", rig=rig)
                started += 1
            except AssertionError as exc:  # reported, the run goes on
                print(f"no session on {rig}: {exc}"[:300], file=sys.stderr)
    return started


def _ask(conn: Any, command: str, rigs: list[str], timeout: float) -> str:
    """Send a command to the browser process; its answer, or ``"timeout"`` (a late answer
    to an earlier command is dropped first)."""
    while conn.poll():
        conn.recv()
    conn.send((command, rigs))
    if not conn.poll(timeout):
        return "timeout"
    status, detail = conn.recv()
    return str(status if status == "ok" else f"{status}: {detail}")


def run(seconds: float = 10.0, warmup: float = 4.0, setup_s: float = 180.0) -> dict[str, Any]:
    from pydantic import SecretStr

    from server.app import create_app
    from server.ingest_bench import publish, seed_sessions
    from server.settings import Settings
    from server.viewer.router import hub_of
    from tests.runtime.conftest import free_port
    from tests.server.conftest import PASSWORD, SECRET
    from tests.viewer.stack import poll, prepare_database, serve

    ctx = mp.get_context("spawn")
    tmp = Path(tempfile.mkdtemp(prefix="rehab-viewer-cpu-"))
    url = f"sqlite:///{tmp / 'cpu.db'}"
    prepare_database(url)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = Settings(database_url=url, secret_key=SecretStr(SECRET), zenoh_listen=[endpoint])
    app = create_app(settings, bridge=True)
    server, serving, base = serve(app)
    hub = hub_of(app)
    hub.linger_s = 1.0
    sessions = seed_sessions(app.state.db, INGEST_RIGS)
    bridge = app.state.bridge

    ours, theirs = ctx.Pipe()
    browser = ctx.Process(target=_browser, args=(base, PASSWORD, theirs))
    browser.start()  # starts beside the rigs (both are slow to start on a loaded machine)
    stop_rigs, rigs_ready = ctx.Event(), ctx.Event()
    rigs = ctx.Process(target=_rigs, args=(endpoint, str(tmp / "journal"), stop_rigs, rigs_ready))
    rigs.start()
    ingest_ready = ctx.Event()
    # The publisher runs for the whole run: at most its bound (then it ends by itself).
    bound = 3 * setup_s + len(PHASES) * (2 * setup_s + warmup + seconds + 30.0)
    ingest = ctx.Process(target=publish, args=(endpoint, sessions, bound, ingest_ready))
    results: dict[str, Any] = {
        "cores": os.cpu_count(),
        "load_average_1min_at_start": round(os.getloadavg()[0], 1),
        "browser_priority": "nice 19 (Chromium and all its processes)",
    }
    others = {"browser": browser, "rigs": rigs, "publisher": ingest}
    try:
        rigs_ready.wait(setup_s)
        online = poll(
            lambda: all(r in bridge.live and bridge.live[r].online for r in RIGS), setup_s
        )
        results["rigs_online"] = online
        results["sessions_running"] = _start_sessions(app, server, base) if online else 0
        ingest.start()
        ingest_ready.wait(setup_s)
        time.sleep(2.0)
        poll(lambda: ours.poll() or not browser.is_alive(), setup_s)
        browser_up = ours.poll() and ours.recv()[0] == "up"
        results["browser"] = "up" if browser_up else "did not start"
        for name, watched in PHASES:
            notes = set()
            t0 = time.monotonic()
            for k, rig in enumerate(watched, 1):  # one page at a time, all within setup_s
                left = setup_s - (time.monotonic() - t0)
                if left <= 0 or not browser_up:
                    notes.add("no browser" if not browser_up else f"setup took over {setup_s} s")
                    break
                notes.add(_ask(ours, "watch", [rig], left))

                def watching(n: int = k) -> bool:
                    return sum(v.viewers for v in list(hub.views.values())) >= n

                poll(watching, max(0.0, setup_s - (time.monotonic() - t0)), 0.2)
            setup = time.monotonic() - t0
            time.sleep(warmup)
            offered = 1000 * (INGEST_RIGS + results["sessions_running"])
            results[name] = measure = _measure(bridge, hub, seconds, others, offered)
            measure["viewers"] = f"{measure.pop('viewers_connected')} of {len(watched)}"
            measure["viewers_connected_in_s"] = round(setup, 1)
            if notes - {"ok"}:
                measure["note"] = "; ".join(sorted(notes - {"ok"}))
            print(name, json.dumps(measure), flush=True)
            if watched and browser_up:
                _ask(ours, "close", [], setup_s)
                poll(lambda: not hub.views, 30.0)  # linger 1 s, then the views stop
    finally:
        if browser.is_alive():
            ours.send(("quit", []))
            browser.join(30)
        for proc in (browser, ingest):
            if proc.is_alive():
                proc.terminate()
        stop_rigs.set()
        rigs.join(30)
        server.should_exit = True  # the app's shutdown stops the viewers and the bridge
        serving.join(30)
    return results


def tree_cpu_s(root: int | None) -> float:
    """CPU time (s, user + system) of process ``root`` and all its living descendants,
    read from ``/proc``; 0 without such a process."""
    if root is None:
        return 0.0
    tick = os.sysconf("SC_CLK_TCK")
    parent: dict[int, int] = {}
    used: dict[int, float] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:  # gone meanwhile
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (name) "
        pid = int(entry.name)
        parent[pid] = int(fields[1])
        used[pid] = (int(fields[11]) + int(fields[12])) / tick
    total, stack = 0.0, [root]
    children: dict[int, list[int]] = {}
    for pid, ppid in parent.items():
        children.setdefault(ppid, []).append(pid)
    while stack:
        pid = stack.pop()
        total += used.get(pid, 0.0)
        stack.extend(children.get(pid, []))
    return total


def _measure(
    bridge: Any,
    hub: Any,
    seconds: float,
    others: dict[str, Any] | None = None,
    offered: int = INGEST_RIGS * 1000,
) -> dict[str, Any]:
    """One phase: server CPU (and that of the processes in ``others``, by name), stored
    samples per second, worst ingest lag and its growth, scene updates."""
    from server.viewer.hub import LiveView

    others = others or {}
    views = list(hub.views.values())
    shown0 = sum(v.scene.samples_shown for v in views if isinstance(v, LiveView))
    stored0 = bridge.counters.samples_stored
    other0 = {k: tree_cpu_s(p.pid) for k, p in others.items()}
    cpu0, wall0 = time.process_time(), time.monotonic()
    lags = [bridge.ingest_lag()]
    while time.monotonic() - wall0 < seconds:
        time.sleep(0.2)
        lags.append(bridge.ingest_lag())
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0
    other = {
        f"{k}_cpu_percent": round(100.0 * (tree_cpu_s(p.pid) - other0[k]) / wall, 1)
        for k, p in others.items()
    }
    shown = sum(v.scene.samples_shown for v in views if isinstance(v, LiveView)) - shown0
    return {
        "server_cpu_percent": round(100.0 * cpu / wall, 1),
        **other,
        "stored_samples_per_s": round((bridge.counters.samples_stored - stored0) / wall),
        "offered_samples_per_s": offered,
        "worst_ingest_lag_s": round(max(lags), 3),
        "ingest_lag_growth_s": round(lags[-1] - lags[0], 3),
        "viewer_servers": len(views),
        "viewers_connected": sum(v.viewers for v in views),
        "scene_updates_per_s": round(shown / wall, 1),
        "load_average_1min": round(os.getloadavg()[0], 1),
    }


def table(results: dict[str, Any]) -> str:
    """The phases as a Markdown table."""
    head = (
        "| phase | viewers (connected in s) | viser servers | server CPU % "
        "| browsers CPU % (nice 19) | stored / offered samples/s | worst ingest lag s "
        "| lag growth s | scene updates/s | load (1 min) |"
    )
    rows = [head, "|" + "---|" * 10]
    for name, _ in PHASES:
        m = results.get(name)
        if m is None:
            rows.append(f"| {name} | not reached |" + " |" * 8)
            continue
        rows.append(
            f"| {name} | {m['viewers']} ({m['viewers_connected_in_s']}) | {m['viewer_servers']} "
            f"| {m['server_cpu_percent']} | {m.get('browser_cpu_percent', '')} "
            f"| {m['stored_samples_per_s']} / {m['offered_samples_per_s']} "
            f"| {m['worst_ingest_lag_s']} | {m['ingest_lag_growth_s']} "
            f"| {m['scene_updates_per_s']} "
            f"| {m['load_average_1min']} |"
        )
    return "\n".join(rows)


def _terminated(signum: int, frame: Any) -> None:
    raise SystemExit(f"terminated by signal {signum}")  # the processes beside it are stopped


def main() -> None:
    signal.signal(signal.SIGTERM, _terminated)
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="measured per phase")
    parser.add_argument("--warmup", type=float, default=4.0, help="before each measurement")
    parser.add_argument(
        "--setup-s", type=float, default=180.0, help="bound on each phase's connecting (s)"
    )
    args = parser.parse_args()
    results = run(args.seconds, args.warmup, args.setup_s)
    print(json.dumps(results, indent=2))
    print(table(results))


if __name__ == "__main__":
    main()
