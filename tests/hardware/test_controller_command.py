"""``rehab controller --hardware FILE --simulate-hardware``: the command configures the
bench's drives, comes up on the bus and stops cleanly on SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from controller.hardware.rigfile import EXAMPLES
from tests.hardware.conftest import HIL
from tests.runtime.conftest import free_port

pytestmark = pytest.mark.slow


@pytest.mark.parametrize(
    ("path", "rig", "extra"),
    [(HIL, "rig-2", []), (EXAMPLES / "xy-gantry.toml", "rig-3", ["--home"])],
    ids=["two-link", "xy"],
)
def test_the_command_runs_the_rig_file_on_the_bench(
    tmp_path: Path, path: Path, rig: str, extra: list[str]
) -> None:
    """Also the XY gantry's file as it is (incremental encoders: ``--home``)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "controller.cli",
            "controller",
            "--hardware",
            str(path),
            "--simulate-hardware",
            *extra,
            "--listen",
            endpoint,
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
        first = proc.stdout.readline()  # the start line, once the drives are active
        assert first.startswith(f"rig {rig}: hardware "), first
        assert "HIL bench" in first and "1000 Hz" in first
        status = proc.stdout.readline()  # the 5-s status line names the rig's lifecycle
        assert "rig active" in status, status
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            rest, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, rest
