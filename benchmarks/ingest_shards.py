"""Two ingest workers on two shards, 2 × 100 simulated rigs, one worker killed mid-run.

Bounded, on loopback: a Zenoh router (in this process), two ``rehab ingest`` processes
(``--shard 0/2`` and ``--shard 1/2``, each subscribing only to its rigs' keys), two publisher
processes of ``server.ingest_bench`` (100 rigs each, 1 kHz, one 50-sample frame per rig
every 50 ms, with the rigs' liveliness tokens and replay queryables, as a controller's
journal answers), a real database (a SQLite file, or ``--database-url``). At ``--kill-at``
seconds the worker of shard 1 is killed (SIGKILL), and restarted ``--down`` seconds later with
the same shard: what it had received but not stored, and what came while it was down, is
fetched from the rigs by its gap filler (the first frame it hears shows the hole; the rigs
stream no status, so it must be back before they stop: keep ``--kill-at`` + ``--down`` + its
start-up, several seconds on a loaded machine, below ``--seconds``). Prints the figures as
JSON: samples published and stored per session (each exactly once: contiguous, no chunk
twice), each worker's rigs, samples per second, CPU, worst lag, and the samples the
restarted worker replayed.

    python benchmarks/ingest_shards.py                 # 2 × 100 rigs, 30 s
    python benchmarks/ingest_shards.py --rigs 20 --seconds 10
    python benchmarks/ingest_shards.py --database-url postgresql+psycopg://…/bench
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from server.bridge.shard import shard_of  # noqa: E402
from server.db import Database  # noqa: E402
from server.ingest_bench import publish, seed_sessions, stored_ranges  # noqa: E402
from server.migrate import upgrade  # noqa: E402

TICK_S = os.sysconf("SC_CLK_TCK")


def _endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Worker:
    """One ``rehab ingest --shard I/N --stats 1`` process and the figures it prints."""

    def __init__(self, shard: str, url: str, endpoint: str, log: Path) -> None:
        self.shard, self.url, self.endpoint, self.log = shard, url, endpoint, log
        self.lines: list[dict[str, Any]] = []
        self.runs: list[list[dict[str, Any]]] = []
        self.cpu_s = 0.0
        self.proc: subprocess.Popen[str] | None = None

    def start(self) -> None:
        env = os.environ | {
            "REHAB_DATABASE_URL": self.url,
            "REHAB_DEMO": "1",  # plain TCP on loopback (no certificates)
            "REHAB_ZENOH_MODE": "client",
            "REHAB_ZENOH_CONNECT": json.dumps([self.endpoint]),
            "REHAB_RIG_LOST_GRACE_S": "3600",  # the publisher's rigs send no status
        }
        cmd = [sys.executable, "-m", "server.cli", "ingest", "--shard", self.shard, "--stats", "1"]
        self.lines = []
        self.runs.append(self.lines)
        self.proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=self.log.open("a"),
            text=True,
        )
        threading.Thread(target=self._read, args=(self.proc, self.lines), daemon=True).start()

    def _read(self, proc: subprocess.Popen[str], into: list[dict[str, Any]]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("{"):
                into.append(json.loads(line))

    def _cpu(self) -> float:
        assert self.proc is not None
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICK_S

    def kill(self) -> None:
        assert self.proc is not None
        self.cpu_s += self._cpu()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self) -> None:
        assert self.proc is not None
        self.cpu_s += self._cpu()
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(60)

    def up(self) -> bool:
        return bool(self.lines)


def _figures(lines: list[dict[str, Any]], since: float, until: float) -> dict[str, Any]:
    """A worker's figures of one run: samples stored per second while the rigs published
    (wall times ``since`` … ``until``), its worst lag, what it replayed."""
    inside = [x for x in lines if since <= x["t"] <= until] or lines
    a, b, last = inside[0], inside[-1], lines[-1]
    span = b["t"] - a["t"]
    return {
        "rigs": last["rigs"],
        "samples_stored": last["samples_stored"],
        "samples_per_s_while_publishing": (
            round((b["samples_stored"] - a["samples_stored"]) / span) if span > 0 else None
        ),
        "gap_samples_filled": last["gap_samples_filled"],
        "worst_lag_s": max(x["lag_s"] for x in lines),
        "db_write_s": last["db_write_s"],
    }


def run(
    rigs: int = 200,
    seconds: float = 30.0,
    kill_at: float = 10.0,
    down: float = 3.0,
    database_url: str | None = None,
) -> dict[str, Any]:
    import zenoh

    from controller.protocol.transport import zenoh_config

    tmp = Path(tempfile.mkdtemp(prefix="rehab-shards-"))
    url = database_url or f"sqlite:///{tmp / 'shards.db'}"
    upgrade(url)
    db = Database(url)
    sessions = seed_sessions(db, rigs)
    endpoint = _endpoint()
    router = zenoh.open(zenoh_config("router", listen=[endpoint]))
    workers = [Worker(f"{i}/2", url, endpoint, tmp / f"worker-{i}.log") for i in range(2)]
    for w in workers:
        w.start()
    deadline = time.monotonic() + 120
    while not all(w.up() for w in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    ctx = mp.get_context("spawn")
    halves = [sessions[: rigs // 2], sessions[rigs // 2 :]]
    readies = [ctx.Event() for _ in halves]
    publishers = [
        ctx.Process(target=publish, args=(endpoint, half, seconds, ready, True, 600.0))
        for half, ready in zip(halves, readies, strict=True)
    ]
    for p in publishers:
        p.start()
    for ready in readies:
        ready.wait(120)
    t0, wall0 = time.monotonic(), time.time()
    time.sleep(kill_at)
    victim = workers[1]
    victim.kill()
    killed_at = time.monotonic() - t0
    time.sleep(down)
    victim.start()
    restarted_at = time.monotonic() - t0
    while not victim.up() and time.monotonic() - t0 < seconds:
        time.sleep(0.1)
    up_at = time.monotonic() - t0  # its first figures: started, subscribed, stats running
    time.sleep(max(0.0, seconds - (time.monotonic() - t0)))
    published_s, wall1 = time.monotonic() - t0, time.time()
    expected = int(seconds / 0.05) * 50
    caught_up = None
    end = time.monotonic() + 300
    while time.monotonic() < end:
        stored = stored_ranges(db)
        if len(stored) == rigs and all(n >= expected for _, n, _, _ in stored.values()):
            caught_up = time.monotonic() - t0
            break
        time.sleep(0.5)
    time.sleep(2.0)  # one more figure line from each worker
    for p in publishers:  # the rigs' journals are no longer needed
        p.terminate()
        p.join()
    for w in workers:
        w.stop()
    router.close()
    stored = stored_ranges(db)
    exact = sum(
        1 for _, sid in sessions if sid in stored and stored[sid][1:] == (expected, 0, expected - 1)
    )
    total = sum(n for _, n, _, _ in stored.values())
    rigs_of = [sum(1 for r, _ in sessions if shard_of(r, 2) == i) for i in range(2)]
    out = {
        "rigs": rigs,
        "rigs_per_shard": rigs_of,
        "seconds_published": round(published_s, 1),
        "samples_published": rigs * expected,
        "samples_stored": total,
        "samples_lost": rigs * expected - total,
        "sessions_stored_exactly_once": f"{exact}/{rigs}",
        "worker_1_killed_at_s": round(killed_at, 1),
        "worker_1_restarted_at_s": round(restarted_at, 1),
        "worker_1_up_again_at_s": round(up_at, 1),
        "all_stored_at_s": round(caught_up, 1) if caught_up is not None else None,
        "database": url.split(":", 1)[0],
        "workers": [],
    }
    for w in workers:
        per_run = [_figures(lines, wall0, wall1) for lines in w.runs if lines]
        out["workers"].append(
            {"shard": w.shard, "cpu_s": round(w.cpu_s, 1), "runs": per_run, "log": str(w.log)}
        )
    db.engine.dispose()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rigs", type=int, default=200, help="rigs in all (two publishers)")
    parser.add_argument("--seconds", type=float, default=30.0, help="s each rig publishes")
    parser.add_argument("--kill-at", type=float, default=10.0, help="s: SIGKILL worker 1")
    parser.add_argument("--down", type=float, default=3.0, help="s before it is restarted")
    parser.add_argument("--database-url", default=None)
    args = parser.parse_args()
    report = run(args.rigs, args.seconds, args.kill_at, args.down, args.database_url)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
