"""The server's import boundary (issue 12): it imports the law, the protocol and the
simulator, never the rig runtime; the limits the forensics explain come from what the rig
reports, else from defaults held equal to the runtime's here (tests may import both)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.protocol.telemetry import FLAG_SESSION, FLAG_STOPPED, SAMPLE_DTYPE
from controller.runtime.limits import RuntimeLimits
from server.insight.forensics import RigLimits, stop_record

ROOT = Path(__file__).resolve().parents[2]

#: Imports every module of the ``server`` package in a fresh interpreter and prints which
#: ``controller.runtime`` modules each one brought in.
_IMPORT_ALL = """
import importlib, json, pkgutil, sys
import server
names = sorted(m.name for m in pkgutil.walk_packages(server.__path__, "server."))
brought = {}
for name in names:
    before = {k for k in sys.modules if k.split(".")[:2] == ["controller", "runtime"]}
    importlib.import_module(name)
    after = {k for k in sys.modules if k.split(".")[:2] == ["controller", "runtime"]}
    if after - before:
        brought[name] = sorted(after - before)
print(json.dumps({"modules": names, "runtime": brought}))
"""


def test_no_server_module_imports_the_rig_runtime() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _IMPORT_ALL],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert "server.insight.forensics" in out["modules"]
    assert "server.app" in out["modules"] and len(out["modules"]) > 30
    assert out["runtime"] == {}


def test_the_forensics_defaults_are_the_runtimes() -> None:
    runtime, ours = RuntimeLimits(), RigLimits()
    for name in ("speed", "force", "force_samples", "stale_s", "watchdog_s", "link_grace_s"):
        assert getattr(ours, name) == getattr(runtime, name), name
    assert ours.source == "rig defaults"


def _force_stop_samples(force_n: float) -> np.ndarray:
    """1 s at 1 kHz: the hand still on the path, a constant push of ``force_n`` N, the
    stop latched at the last 100 samples."""
    s = np.zeros(1000, dtype=SAMPLE_DTYPE)
    s["seq"] = np.arange(1000)
    s["t"] = np.arange(1000) * 1e-3
    s["x"] = s["x_des"] = (0.4, 0.1)
    s["f_h"] = (force_n, 0.0)
    s["flags"] = FLAG_SESSION
    s["flags"][900:] |= FLAG_STOPPED
    return s


def test_a_force_stop_is_explained_against_the_limit_the_rig_reported() -> None:
    event = {"kind": "safety_stop", "detail": "force limit", "seq": 900, "t": 0.9}
    samples = _force_stop_samples(65.0)
    reported = RigLimits.reported({"limits": {"force": 60.0, "force_samples": 3}})
    assert (reported.force, reported.force_samples, reported.source) == (60.0, 3, "rig")
    record = stop_record(event, samples, {}, limits=reported)
    assert (record["cause"], record["limit"], record["unit"]) == ("force", 60.0, "N")
    assert record["value"] == pytest.approx(65.0) and record["limits_from"] == "rig"
    assert "over the 60 N limit" in record["explanation"]
    default = stop_record(event, samples, {})
    assert default["limit"] == RuntimeLimits().force and default["limits_from"] == "rig defaults"


@pytest.mark.parametrize(
    "snapshot",
    [
        None,
        {},
        {"limits": "fast"},
        {"limits": {"force": -1.0, "speed": float("inf"), "stale_s": True, "watchdog_s": "x"}},
    ],
)
def test_limits_a_rig_did_not_report_sensibly_are_the_defaults(snapshot: object) -> None:
    assert RigLimits.reported(snapshot) == RigLimits()  # type: ignore[arg-type]


def test_the_first_snapshot_with_limits_counts() -> None:
    got = RigLimits.reported({"state": "stopped"}, {"limits": {"speed": 1.5}})
    assert got.speed == 1.5 and got.force == RigLimits().force and got.source == "rig"
