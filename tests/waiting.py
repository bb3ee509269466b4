"""Waiting in tests: one way to wait for a condition (never a bare sleep and a hope)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def poll(predicate: Callable[[], Any], timeout: float = 30.0, every: float = 0.02) -> Any:
    """``predicate()``'s first truthy value within ``timeout`` s (checked every ``every`` s),
    else its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(every)
    return predicate()


def wait_for(
    predicate: Callable[[], Any],
    timeout: float = 30.0,
    every: float = 0.02,
    why: Callable[[], str] = str,
) -> Any:
    """:func:`poll`, failing the test when the condition is not met in time; ``why()`` adds
    what the test knows of the state to the failure."""
    value = poll(predicate, timeout, every)
    if not value:
        raise AssertionError(f"condition not met in {timeout:g} s {why()}".rstrip())
    return value
