"""Dashboard figures in headless Chromium against the real server (run from the repository
root: ``python benchmarks/web_bench.py [--only review] [--live-seconds 60] [--json]``).

- **patient list**: time from navigation to the list of 500 patients painted (and the
  browser's first contentful paint), signed in, SQLite.
- **session review**: a stored 30-minute session at 1 kHz (1.8 M samples, made by the
  simulator and stored as the bridge stores it): time from navigation to the page ready
  (metrics, path and charts drawn).
- **live charts**: a session on a simulated rig over Zenoh on loopback, the live page open
  for ``--live-seconds`` in each of four phases of the 3D view (hidden as the page starts;
  shown and in view; shown but scrolled out of view, so paused; hidden by its switch):
  animation frames and chart redraws per second and the JS heap; then the
  emergency stop pressed on that page: time from the click to the rig latched in ``estop``
  (browser → server → Zenoh → rig, all on this machine).

Figures vary with the machine; nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--enable-unsafe-swiftshader",
]
PASSWORD = "bench orbit canvas lantern"
SECRET = "bench-secret-" + "x" * 40


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _prepare(url: str, patients: int, minutes: int = 30) -> str:
    """Users, ``patients`` patients and one stored ``minutes``-minute session; its id."""
    import numpy as np

    from controller.protocol import Exercise
    from server.auth.service import create_user
    from server.bootstrap import ensure_reference_data
    from server.db import Database, utcnow
    from server.demo import simulated_samples
    from server.migrate import upgrade
    from server.patients.models import Patient
    from server.patients.service import effective_params
    from server.rigs.models import Rig
    from server.sessions.models import SessionState, TelemetryChunk, TherapySession
    from server.sessions.service import finalise_session
    from server.sessions.store import CODEC, encode_chunk, summarise
    from server.stages.models import Stage

    upgrade(url)
    db = Database(url)
    ensure_reference_data(db)
    with db.writer() as s:
        create_user(s, "tina", PASSWORD, "therapist", full_name="Tina Therapist")
        stages = [st.id for st in s.query(Stage).order_by(Stage.position)]
        for i in range(patients):
            s.add(
                Patient(
                    code=f"B-{i:04d}", name=f"Bench Patient {i}", stage_id=stages[i % len(stages)]
                )
            )
        s.add(Rig(id="rig-bench", name="bench"))
        s.commit()
        patient = s.query(Patient).filter(Patient.code == "B-0000").one()
        session_id = str(uuid.uuid4())
        minute = simulated_samples("tremor", 0.03, 60.0, seed=1)
        t_span = float(minute["t"][-1] - minute["t"][0]) + 1e-3
        started = utcnow()
        row = TherapySession(
            id=session_id, patient_id=patient.id, rig_id="rig-bench",
            exercise=Exercise().model_dump(), params=effective_params(patient).to_dict(),
            state=SessionState.COMPLETED.value, reason="benchmark", created_at=started,
            started_at=started, ended_at=started, first_seq=0, last_seq=minutes * minute.size - 1,
            created_by="tina",
        )  # fmt: skip
        s.add(row)
        s.flush()
        for k in range(minutes):
            part = minute.copy()
            part["seq"] = np.arange(part.size) + k * minute.size
            part["t"] = minute["t"] + k * t_span
            for a in range(0, part.size, 1000):
                chunk = part[a : a + 1000]
                data, t0, t1 = encode_chunk(chunk)
                s.add(
                    TelemetryChunk(
                        session_id=row.id, first_seq=int(chunk["seq"][0]),
                        last_seq=int(chunk["seq"][-1]), n=int(chunk.size), t0=t0, t1=t1,
                        codec=CODEC, data=data, summary=summarise(chunk),
                    )
                )  # fmt: skip
        s.flush()
        finalise_session(s, row.id)
        row.state = SessionState.COMPLETED.value
        s.commit()
    db.engine.dispose()
    return session_id


def _serve(url: str, connect: list[str]) -> tuple[str, Any, threading.Thread]:
    import uvicorn
    from pydantic import SecretStr

    from server.app import create_app
    from server.settings import Settings
    from server.web import attach

    settings = Settings(
        database_url=url, secret_key=SecretStr(SECRET), zenoh_enabled=bool(connect),
        zenoh_connect=connect,
    )  # fmt: skip
    app = create_app(settings, bridge=bool(connect))
    attach(app)
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    return f"http://127.0.0.1:{port}", server, thread


def _sign_in(page: Any, base: str) -> None:
    page.goto(base + "/signin")
    page.get_by_label("Username").fill("tina")
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_test_id("who").wait_for()


_READY_LIST = (
    """() => document.querySelectorAll('[data-testid=patient-table] tbody tr').length >= 500"""
)
_READY_REVIEW = """() => {
  const m = document.querySelector('[data-testid=review][data-ready=yes]');
  return m && document.querySelector('[data-testid=metrics]')
    && document.querySelectorAll('[data-testid=review-distance] canvas').length > 0;
}"""


def _at_first(ready: str) -> str:
    """``ready`` that also records in the page the moment it first holds (``__readyAt``, ms
    from navigation), so the figure does not include the round trip back to Playwright."""
    return f"""() => {{
  if (window.__readyAt === undefined && ({ready})()) window.__readyAt = performance.now();
  return window.__readyAt !== undefined;
}}"""


def _timed(page: Any, url: str, ready: str, runs: int) -> list[float]:
    """ms from navigation start to ``ready`` (checked on every animation frame)."""
    out = []
    for _ in range(runs):
        page.goto(url, wait_until="commit")
        try:
            page.wait_for_function(_at_first(ready), polling="raf", timeout=60_000)
        except Exception:
            page.screenshot(path="var/web_bench_failure.png", full_page=True)
            print(f"not ready: {url} (screenshot var/web_bench_failure.png)", file=sys.stderr)
            raise
        out.append(float(page.evaluate("window.__readyAt")))
    return out


@contextlib.contextmanager
def _rig(endpoint: str, tmp: Path) -> Iterator[Any]:
    """A simulated rig listening on ``endpoint`` (Zenoh on loopback)."""
    from controller.law.presets import SIM_DEFAULT
    from controller.runtime.limits import RuntimeLimits
    from controller.runtime.node import RigNode, simulated_rig

    node = RigNode(
        "rig-live", simulated_rig("tremor"), params=SIM_DEFAULT.replace(a_h=0.03),
        limits=RuntimeLimits(overrun_streak=10**9), listen=[endpoint],
        journal_dir=tmp / "journal",
    )  # fmt: skip
    with node:
        yield node


def _requests(page: Any) -> list[dict[str, Any]]:
    """The API requests of the last navigation: path, start and duration (ms), bytes."""
    entries = page.evaluate(
        """() => performance.getEntriesByType('resource')
            .filter((e) => e.name.includes('/api/'))
            .map((e) => ({path: new URL(e.name).pathname + new URL(e.name).search,
                          start_ms: Math.round(e.startTime), ms: Math.round(e.duration),
                          kB: Math.round(e.encodedBodySize / 1024)}))"""
    )
    return list(entries)


def _estop_ms(page: Any, core: Any) -> float:
    """Click the page's emergency stop; ms from the click to ``core`` latched in estop."""
    latched: list[float] = []

    def watch() -> None:
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not latched:
            if core.state.value == "estop":
                latched.append(time.time() * 1000.0)
            time.sleep(0.0002)

    page.evaluate(
        "document.addEventListener('click', () => { window.__clickAt = Date.now(); }, true)"
    )
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    page.get_by_test_id(f"estop-{core.rig_id}").click()
    watcher.join(timeout=12.0)
    if not latched:
        return float("nan")
    return latched[0] - float(page.evaluate("window.__clickAt"))


def _sample(page: Any, cdp: Any, seconds: float) -> list[dict[str, Any]]:
    """``seconds`` of the live page: animation frames (``__rehabFrames``) and chart redraws
    (``__rehabRedraws``: new data set on the charts) per second, JS heap and DOM nodes, in six
    samples."""
    samples = []
    t0 = time.monotonic()
    count = "[window.__rehabFrames ?? 0, window.__rehabRedraws ?? 0]"
    last_frames, last_redraws = page.evaluate(count)
    last_t = t0
    while time.monotonic() - t0 < seconds:
        time.sleep(min(5.0, seconds / 6))
        now = time.monotonic()
        frames, redraws = page.evaluate(count)
        metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
        samples.append(
            {
                "t_s": round(now - t0, 1),
                "fps": round((frames - last_frames) / (now - last_t), 1),
                "redraws_per_s": round((redraws - last_redraws) / (now - last_t), 1),
                "js_heap_mb": round(metrics["JSHeapUsedSize"] / 2**20, 2),
                "dom_nodes": int(metrics["Nodes"]),
            }
        )
        last_frames, last_redraws, last_t = frames, redraws, now
    return samples


def _live(
    page: Any, context: Any, base: str, seconds: float, core: Any
) -> tuple[dict[str, list[dict[str, Any]]], float]:
    """Frames and chart redraws per second and JS heap of the live page of a session on the
    simulated rig, ``seconds`` in each of four phases of the 3D view (hidden as the page
    starts, shown and in view, shown but scrolled out of view so paused, hidden again by its
    switch), then the emergency stop's latency (ms) from that page."""
    import httpx

    with httpx.Client(base_url=base, timeout=10.0) as c:
        r = c.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        c.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        end = time.monotonic() + 20
        while time.monotonic() < end and not any(x["online"] for x in c.get("/api/rigs").json()):
            time.sleep(0.2)
        pid = c.get("/api/patients", params={"q": "B-0001"}).json()[0]["id"]
        created = c.post("/api/sessions", json={"patient_id": pid, "rig_id": "rig-live"})
        live = created.json()
        if created.status_code != 201:
            raise SystemExit(f"web_bench: the live session was refused: {created.text}")
        page.close()  # a fresh page: no DOM left from the list and the review
        page = context.new_page()
        page.goto(f"{base}/sessions/{live['id']}/live")
        page.get_by_test_id("rig-state").wait_for()
        cdp = context.new_cdp_session(page)
        cdp.send("Performance.enable")
        phases: dict[str, list[dict[str, Any]]] = {}
        phases["view hidden (start)"] = _sample(page, cdp, seconds)
        page.get_by_test_id("viewer-toggle").click()
        page.locator(".viewer-slot").scroll_into_view_if_needed()
        frame = page.frame_locator("[data-testid=viewer-frame]")
        frame.locator("canvas").first.wait_for(state="attached", timeout=180_000)
        frame.get_by_text("rig-live").first.wait_for(timeout=180_000)
        phases["view shown, in view"] = _sample(page, cdp, seconds)
        page.evaluate("window.scrollTo(0, 0)")
        page.get_by_test_id("viewer-paused").wait_for()
        phases["view shown, scrolled out (paused)"] = _sample(page, cdp, seconds)
        page.locator(".viewer-slot").scroll_into_view_if_needed()
        page.get_by_test_id("viewer-frame").wait_for()
        page.get_by_test_id("viewer-toggle").click()
        page.get_by_test_id("viewer-hidden").wait_for()
        phases["view hidden by its switch"] = _sample(page, cdp, seconds)
        estop = _estop_ms(page, core)
    return phases, estop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patients", type=int, default=500)
    parser.add_argument("--live-seconds", type=float, default=60.0)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--only",
        choices=("list", "review", "live"),
        help="measure one page only (review: no rig and no Zenoh are started)",
    )
    args = parser.parse_args()
    wanted = {args.only} if args.only else {"list", "review", "live"}

    from playwright.sync_api import sync_playwright

    from server.web import WEB_ROOT, build_if_stale

    build_if_stale(WEB_ROOT)
    figures: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'bench.db'}"
        t = time.perf_counter()
        session_id = _prepare(url, args.patients)
        figures["prepare_s"] = round(time.perf_counter() - t, 1)

        with contextlib.ExitStack() as stack:
            endpoint = ""
            node: Any = None
            if "live" in wanted:
                endpoint = f"tcp/127.0.0.1:{_free_port()}"
                node = stack.enter_context(_rig(endpoint, Path(tmp)))
            p = stack.enter_context(sync_playwright())
            base, server, thread = _serve(url, [endpoint] if endpoint else [])
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            context = browser.new_context(viewport={"width": 768, "height": 1024})
            context.add_init_script("localStorage.setItem('rehab.viewer', 'off')")
            page = context.new_page()
            _sign_in(page, base)
            if "list" in wanted:
                times = _timed(page, base + "/patients", _READY_LIST, args.runs)
                fcp = page.evaluate(
                    "performance.getEntriesByName('first-contentful-paint')[0]?.startTime ?? null"
                )
                figures["patient_list_ms"] = {
                    "median": sorted(times)[len(times) // 2],
                    "max": max(times),
                    "fcp_ms": fcp,
                }
            if "review" in wanted:
                times = _timed(page, f"{base}/sessions/{session_id}", _READY_REVIEW, args.runs)
                figures["review_30min_ms"] = {
                    "median": sorted(times)[len(times) // 2],
                    "max": max(times),
                    "requests": _requests(page),
                }
            if "live" in wanted:
                figures["live"], figures["estop_click_to_rig_ms"] = _live(
                    page, context, base, args.live_seconds, node.core
                )
            browser.close()
            server.should_exit = True
            thread.join(timeout=15)
    figures["load_average"] = [round(x, 1) for x in os.getloadavg()]
    if args.json:
        print(json.dumps(figures, indent=2))
        return
    print(
        f"set-up ({args.patients} patients, a stored 30-minute session): {figures['prepare_s']} s"
    )
    if "patient_list_ms" in figures:
        pl = figures["patient_list_ms"]
        print(
            f"patient list, {args.patients} patients painted: median {pl['median']:.0f} ms, "
            f"max {pl['max']:.0f} ms (first contentful paint {pl['fcp_ms']:.0f} ms)"
        )
    if "review_30min_ms" in figures:
        rv = figures["review_30min_ms"]
        print(
            f"30-minute session review ready: median {rv['median']:.0f} ms, "
            f"max {rv['max']:.0f} ms; its requests (last run):"
        )
        for r in rv["requests"]:
            print(f"    {r['start_ms']:5d} ms +{r['ms']:4d} ms {r['kB']:5d} kB  {r['path']}")
    if "live" in figures:
        print("live page, per phase of the 3D view (means of its samples)")
        for phase, samples in figures["live"].items():
            fps = sum(x["fps"] for x in samples) / len(samples)
            redraws = sum(x["redraws_per_s"] for x in samples) / len(samples)
            each = ", ".join(f"{x['fps']:.0f}/{x['redraws_per_s']:.0f}" for x in samples)
            print(
                f"  {phase:36s} {fps:5.1f} fps  {redraws:5.1f} chart redraws/s  "
                f"(fps/redraws per sample: {each}; heap {samples[-1]['js_heap_mb']:.1f} MB)"
            )
        print(f"emergency stop: click -> rig latched {figures['estop_click_to_rig_ms']:.1f} ms")
    print(f"load average at the end (1, 5, 15 min): {figures['load_average']}")


if __name__ == "__main__":
    main()
