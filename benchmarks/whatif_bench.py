"""What-if replay figures (run from the repository root:
``python benchmarks/whatif_bench.py [--minutes 30] [--quality-seconds 60] [--json]``).

- **timing**: a stored session of ``--minutes`` at 1 kHz (made by the simulator with the
  edge-riding patient and stored as the bridge stores it, SQLite) replayed through the
  server's own worker pool: the worker's start and warm-up (what the server does in the
  background at startup: process start, imports, a tiny fit and replay that loads the
  compiled code), then the first what-if on the warm worker (load, fit, replay, metrics)
  and a second one with another ``a_h`` (cached fit: replay and metrics only). Wall and
  CPU seconds of the worker; the request wall time is what a therapist waits.
- **quality**: for several simulated patients (``--quality-seconds`` each, a_h = 2 cm):
  the replay with the recording's own ``a_h`` against the recording (time in H-DR, RMS
  error), and the prediction at a_h = 3 cm against the same patient simulated there.

Figures vary with the machine and its load; nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def timing(minutes: float) -> dict[str, Any]:
    from server.db import Database
    from server.insight import worker
    from server.migrate import upgrade
    from server.sessions.models import TherapySession
    from tests.server.insight_sessions import EDGE_RIDER, add_patient, store_session

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade(url)
        db = Database(url)
        t0 = time.perf_counter()
        sid = store_session(db, add_patient(db), EDGE_RIDER, duration=60.0 * minutes)
        made = time.perf_counter() - t0
        with db.sessions() as s:
            row = s.get(TherapySession, sid)
            assert row is not None
            params, samples = dict(row.params), row.samples_stored
        db.engine.dispose()
        pool = worker.ReplayPool(cpu_s=120.0, wall_s=300.0)
        try:
            # What the server does at startup, in the background: start the worker, warm it.
            t0 = time.perf_counter()
            starting = pool.prestart(url)
            if starting is not None:
                starting.join()
            warm = pool.warmed(timeout=300.0) or {"wall_s": float("nan"), "cpu_s": float("nan")}
            cold = time.perf_counter() - t0
            runs = []
            for a_h in (0.02, 0.03):
                t0 = time.perf_counter()
                out = pool.run("bench", worker.job, url, sid, {**params, "a_h": a_h})
                runs.append(
                    {
                        "a_h": a_h,
                        "request_wall_s": time.perf_counter() - t0,
                        **out["timing"],
                        "recorded_hdr": out["recorded"]["time_fraction"]["H-DR"],
                        "predicted_hdr": out["predicted"]["time_fraction"]["H-DR"],
                        "recorded_rms_m": out["recorded"]["rms_error_m"],
                        "predicted_rms_m": out["predicted"]["rms_error_m"],
                    }
                )
        finally:
            pool.shutdown()
    return {
        "minutes": minutes,
        "samples": samples,
        "store_s": made,
        "cold_worker_s": cold,
        "warm_up_wall_s": warm["wall_s"],
        "warm_up_cpu_s": warm["cpu_s"],
        "runs": runs,
    }


def quality(seconds: float) -> list[dict[str, Any]]:
    from controller.analysis.metrics import session_metrics
    from controller.law.presets import STAGE_PRESETS
    from controller.protocol.messages import Exercise
    from controller.sim import patients as pt
    from controller.sim.scenarios import simulate
    from controller.sim.telemetry import samples_from_sim
    from server.insight.whatif import compare, fit_patient
    from tests.server.insight_sessions import EDGE_RIDER

    patients: dict[str, pt.PatientModel] = {
        "edge rider (intent 2.2 cm off)": EDGE_RIDER,
        "intent, 0.3 s late": pt.IntentFollowing(lag=0.3),
        "push 5 N across": pt.Push("perpendicular", 5.0, start=1.0),
        "intent + tremor + spasticity": pt.Composite(
            (pt.IntentFollowing(lag=0.2), pt.Tremor(amplitude=3.0), pt.Spasticity(gain=40.0))
        ),
        "fatigue (tau 20 s)": pt.Fatigue(tau=20.0),
        "against the motion 8 N": pt.Conflicting(mode="against"),
    }
    ex = Exercise(duration=seconds)
    law = STAGE_PRESETS[2].params  # a_h = 2 cm
    wider = law.replace(a_h=0.03)
    rows = []
    for name, model in patients.items():
        rec = simulate(law, ex.path(), model, duration=seconds, seed=7)
        fit = fit_patient(samples_from_sim(rec), ex)
        own = compare(fit, law)
        pred = compare(fit, wider, own["recorded"])["predicted"]
        truth = session_metrics(
            samples_from_sim(simulate(wider, ex.path(), model, duration=seconds, seed=7))
        )
        rows.append(
            {
                "patient": name,
                "force_r2": fit.r2,
                "recorded_hdr": own["recorded"]["time_fraction"]["H-DR"],
                "replay_hdr": own["predicted"]["time_fraction"]["H-DR"],
                "recorded_rms_mm": 1000 * own["recorded"]["rms_error_m"],
                "replay_rms_mm": 1000 * own["predicted"]["rms_error_m"],
                "predicted_hdr_3cm": pred["time_fraction"]["H-DR"],
                "true_hdr_3cm": truth["time_fraction"]["H-DR"],
                "predicted_rms_mm_3cm": 1000 * pred["rms_error_m"],
                "true_rms_mm_3cm": 1000 * truth["rms_error_m"],
            }
        )
    return rows


def _quality_line(r: dict[str, Any]) -> str:
    return (
        f"{r['patient']:34} {r['force_r2']:5.3f} "
        f"{100 * r['recorded_hdr']:7.1f}/{100 * r['replay_hdr']:<7.1f} "
        f"{r['recorded_rms_mm']:9.1f}/{r['replay_rms_mm']:<8.1f} "
        f"{100 * r['predicted_hdr_3cm']:9.1f}/{100 * r['true_hdr_3cm']:<9.1f} "
        f"{r['predicted_rms_mm_3cm']:9.1f}/{r['true_rms_mm_3cm']:<8.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--quality-seconds", type=float, default=60.0)
    parser.add_argument("--skip-timing", action="store_true")
    parser.add_argument("--skip-quality", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    out: dict[str, Any] = {}
    if not args.skip_quality:
        out["quality"] = quality(args.quality_seconds)
        if not args.json:
            print(f"fit quality ({args.quality_seconds:g} s sessions at a_h = 2 cm; "
                  "prediction at 3 cm against the same patient simulated at 3 cm)")  # fmt: skip
            print(f"{'patient':34} {'R2':>5} {'H-DR% rec/replay':>16} "
                  f"{'RMS mm rec/replay':>18} {'H-DR%@3 pred/true':>19} "
                  f"{'RMS@3 pred/true':>18}")  # fmt: skip
            for r in out["quality"]:
                print(_quality_line(r), flush=True)
    if not args.skip_timing:
        out["timing"] = timing(args.minutes)
        if not args.json:
            t = out["timing"]
            print(f"\n{t['minutes']:g}-minute session ({t['samples']} samples), stored in "
                  f"{t['store_s']:.1f} s; worker start and warm-up (at server startup, in the "
                  f"background) {t['cold_worker_s']:.1f} s (warm-up in the worker: "
                  f"{t['warm_up_wall_s']:.1f} s wall, {t['warm_up_cpu_s']:.2f} s CPU)")  # fmt: skip
            for r in t["runs"]:
                fit = "cached" if r["fit_cached"] else f"{r['fit_wall_s']:.2f} s"
                print(
                    f"  what-if a_h {100 * r['a_h']:.0f} cm: request {r['request_wall_s']:.2f} s "
                    f"(worker wall {r['wall_s']:.2f} s, CPU {r['cpu_s']:.2f} s, fit {fit}); "
                    f"H-DR recorded {100 * r['recorded_hdr']:.1f} %, predicted "
                    f"{100 * r['predicted_hdr']:.1f} %"
                )
    if args.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
