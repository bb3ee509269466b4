"""``rehab demo`` from a fresh folder: the controller, the server and one session."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.runtime.conftest import free_port

pytestmark = pytest.mark.slow


def test_demo_runs_a_session_end_to_end(tmp_path: Path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "demo",
            "--duration",
            "3",
            "--port",
            str(free_port()),
            "--rig-port",
            str(free_port()),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "rehab demo is running" in result.stdout
    assert "0 missing" in result.stdout
    assert (tmp_path / "var" / "demo.db").exists()
