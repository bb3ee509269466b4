"""Jobs for the replay pool's own tests: standard library only, so a new worker process
starts them without importing the simulator."""

from __future__ import annotations

import time
from typing import Any


def slow_job(seconds: float) -> dict[str, Any]:
    """A job that waits."""
    time.sleep(seconds)
    return {"slept": seconds}


def spin_job(seconds: float) -> dict[str, Any]:
    """A job that burns CPU."""
    end = time.process_time() + seconds
    x = 0
    while time.process_time() < end:
        x += 1
    return {"spun": x}


def loaded_job(names: list[str]) -> dict[str, Any]:
    """Which of the modules ``names`` the worker has imported already."""
    import sys

    return {name: name in sys.modules for name in names}
