"""``rehab demo`` from a fresh folder: the controller, the server and one session — and the
same again on the data the first run left."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.runtime.conftest import free_port

pytestmark = pytest.mark.slow


def _demo(folder: Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "server.cli", "demo", "--duration", "3",
               "--port", str(free_port()), "--rig-port", str(free_port())]  # fmt: skip
    return subprocess.run(command, cwd=folder, capture_output=True, text=True, timeout=180)


def test_demo_runs_a_session_end_to_end_and_again_on_its_own_data(tmp_path: Path) -> None:
    first = _demo(tmp_path)
    assert first.returncode == 0, first.stdout + first.stderr
    assert "rehab demo is running" in first.stdout
    assert "0 missing" in first.stdout
    assert (tmp_path / "var" / "demo.db").exists()
    again = _demo(tmp_path)  # the rig is remembered as seen: it must be waited for anyway
    assert again.returncode == 0, again.stdout + again.stderr
    assert "0 missing" in again.stdout
