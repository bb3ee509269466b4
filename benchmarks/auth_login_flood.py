"""Sign-in throttling under a flood, on loopback, with the production argon2 cost.

A real server (uvicorn, a SQLite file, no Zenoh) on 127.0.0.1. Three phases, bounded:

1. baseline: a signed-in therapist's ``GET /api/patients`` latency;
2. flood: 40 clients × 3 wrong sign-ins at once (the red-team case of issue 8) while the
   therapist keeps reading; the answers the attackers get (401 checked / 429 throttled) and
   the therapist's latency meanwhile;
3. 50 wrong passwords in a row on one account, then the right one: the answers and the
   ``Retry-After`` values.

Run: ``.venv/bin/python -m benchmarks.auth_login_flood`` (about half a minute). Prints figures;
asserts nothing about time.
"""

from __future__ import annotations

import socket
import statistics
import tempfile
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import uvicorn
from pydantic import SecretStr
from sqlalchemy import delete

from server import migrate
from server.app import create_app
from server.auth.service import create_user
from server.auth.throttle import Backoff
from server.auth.throttle_store import LoginThrottle
from server.settings import Settings

PASSWORD = "benchmark pass phrase one"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _percentiles(values: list[float]) -> str:
    values = sorted(values)
    if not values:
        return "no samples"
    p95 = values[min(len(values) - 1, int(0.95 * len(values)))]
    return (
        f"median {statistics.median(values) * 1000:.1f} ms, p95 {p95 * 1000:.1f} ms, "
        f"max {values[-1] * 1000:.1f} ms (n={len(values)})"
    )


def _reads(base: str, csrf_client: httpx.Client, stop: threading.Event) -> list[float]:
    times = []
    while not stop.is_set():
        start = time.perf_counter()
        csrf_client.get(f"{base}/api/patients")
        times.append(time.perf_counter() - start)
        time.sleep(0.02)
    return times


def main() -> None:
    folder = Path(tempfile.mkdtemp(prefix="rehab-login-bench-"))
    url = f"sqlite:///{folder / 'rehab.db'}"
    migrate.upgrade(url)
    settings = Settings(database_url=url, secret_key=SecretStr("b" * 48), zenoh_enabled=False)
    app = create_app(settings, bridge=False)
    with app.state.db.sessions() as db:
        for name in ("tina", "victim"):
            create_user(db, name, PASSWORD, "therapist")
        db.commit()
    port = _free_port()
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        with httpx.Client(timeout=60.0) as tina:
            start = time.perf_counter()
            login = tina.post(
                f"{base}/api/auth/login", json={"username": "tina", "password": PASSWORD}
            )
            print(
                "one sign-in with the production argon2 cost: "
                f"{(time.perf_counter() - start) * 1000:.0f} ms"
            )
            tina.headers["X-CSRF-Token"] = login.json()["csrf_token"]

            stop = threading.Event()
            with ThreadPoolExecutor(1) as pool:
                future = pool.submit(_reads, base, tina, stop)
                time.sleep(2.0)
                stop.set()
                print("baseline GET /api/patients:", _percentiles(future.result()))

            codes: Counter[int] = Counter()
            retry_after: list[int] = []

            def attacker(i: int) -> float:
                begin = time.perf_counter()
                with httpx.Client(timeout=120.0) as client:
                    for j in range(3):
                        r = client.post(
                            f"{base}/api/auth/login",
                            json={"username": f"guess{i}", "password": f"wrong guess {j}"},
                        )
                        codes[r.status_code] += 1
                        if "retry-after" in r.headers:
                            retry_after.append(int(r.headers["retry-after"]))
                return time.perf_counter() - begin

            stop = threading.Event()
            with ThreadPoolExecutor(41) as pool:
                reads = pool.submit(_reads, base, tina, stop)
                begin = time.perf_counter()
                durations = list(pool.map(attacker, range(40)))
                flood_s = time.perf_counter() - begin
                time.sleep(0.5)
                stop.set()
                print(
                    f"flood of 40 clients x 3 wrong sign-ins: {flood_s:.1f} s; "
                    f"answers {dict(codes)}; "
                    f"Retry-After {min(retry_after, default=0)}-{max(retry_after, default=0)} s; "
                    f"slowest attacker {max(durations):.1f} s"
                )
                print(
                    "therapist's GET /api/patients during the flood:", _percentiles(reads.result())
                )

        # Phase 3: the flood's address block would answer everything with 429; start from a
        # fresh throttle (as after the flood is forgotten) to see one account's own backoff.
        app.state.login_guard = None
        with app.state.db.writer() as db:  # the backoff is in the database (every replica's)
            db.execute(delete(LoginThrottle))
            db.commit()
        with httpx.Client(timeout=60.0) as own_browser:
            ok = own_browser.post(
                f"{base}/api/auth/login", json={"username": "victim", "password": PASSWORD}
            )
            assert ok.status_code == 200, ok.text
        answers = []
        with httpx.Client(timeout=60.0) as stranger:
            for k in range(50):
                r = stranger.post(
                    f"{base}/api/auth/login",
                    json={"username": "victim", "password": f"not the password {k}"},
                )
                answers.append((r.status_code, r.headers.get("retry-after")))
            right = stranger.post(
                f"{base}/api/auth/login", json={"username": "victim", "password": PASSWORD}
            )
            own = httpx.post(
                f"{base}/api/auth/login",
                json={"username": "victim", "password": PASSWORD},
                cookies={"rehab_device": own_browser.cookies["rehab_device"]},
            )
        checked = sum(1 for code, _ in answers if code == 401)
        blocks = [int(ra) for code, ra in answers if code == 429 and ra]
        print(
            f"50 wrong passwords in a row on one account: {checked} checked (401), "
            f"{len(blocks)} refused unchecked (429, Retry-After {min(blocks, default=0)}-"
            f"{max(blocks, default=0)} s); then the right one from the stranger's browser: "
            f"{right.status_code} (Retry-After {right.headers.get('retry-after')}); from the "
            f"user's own browser (device cookie): {own.status_code}"
        )
        schedule = Backoff(
            free=settings.login_free_failures_account,
            base_s=settings.login_backoff_base_s,
            max_s=settings.login_backoff_max_s,
            forget_s=settings.login_forget_s,
        )
        for guesses in (10, 20, 100):
            wait = sum(schedule.delay(n) for n in range(1, guesses))
            print(
                f"an attacker who honours Retry-After needs {wait / 60:.1f} min "
                f"for {guesses} guesses"
            )
        print(f"at the cap: {86400 / settings.login_backoff_max_s:.0f} guesses per account per day")
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        app.state.db.engine.dispose()


if __name__ == "__main__":
    main()
