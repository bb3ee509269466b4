"""``rehab controller --sim --kinematics xy``: the simulated gantry's controller comes up on
the bus and stops cleanly on SIGTERM; ``--kinematics`` with a rig file is refused (the file
states its own)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from controller.cli import main
from controller.hardware.rigfile import EXAMPLES
from tests.runtime.conftest import free_port

pytestmark = pytest.mark.slow


def test_the_command_runs_the_simulated_gantry(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "controller",
            "--rig",
            "rig-xy",
            "--sim",
            "--kinematics",
            "xy",
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--journal",
            str(tmp_path),
        ],
        env={**os.environ, "REHAB_DEMO": "1", "PYTHONUNBUFFERED": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert proc.stdout is not None
    try:
        first = proc.stdout.readline()
        assert first.startswith("rig rig-xy: simulated XY gantry, patient passive"), first
        status = proc.stdout.readline()  # the 5-s status line: the loop ticks, idle
        assert status.split()[0] == "idle" and int(status.split()[2]) > 1000, status
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rest, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, rest


def test_kinematics_is_for_the_simulated_rig_only(capsys: pytest.CaptureFixture[str]) -> None:
    xy = str(EXAMPLES / "xy-gantry.toml")
    assert main(["controller", "--hardware", xy, "--kinematics", "xy"]) == 2
    assert "--kinematics is for --sim" in capsys.readouterr().err
