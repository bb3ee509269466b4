"""Shared pieces for runtime tests: free loopback ports, rigs with injected faults."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from controller.runtime.rig import RigReading, SimulatedRig
from tests.ports import free_port as free_port  # re-exported: the tests import it from here


@pytest.fixture
def endpoint() -> Iterator[str]:
    yield f"tcp/127.0.0.1:{free_port()}"


class FaultyRig:
    """A simulated rig whose readings can be spoiled on purpose (the only fake: a rig)."""

    def __init__(self, rig: SimulatedRig) -> None:
        self.inner = rig
        self.arm = rig.arm
        self.nan = False
        self.freeze_stamp: float | None = None
        self.extra_force = np.zeros(2)
        self.read_delay = 0.0

    def read(self) -> RigReading:
        import time

        if self.read_delay:
            time.sleep(self.read_delay)
        r = self.inner.read()
        q = np.full(2, np.nan) if self.nan else r.q
        stamp = self.freeze_stamp if self.freeze_stamp is not None else r.stamp
        return RigReading(stamp=stamp, q=q, qd=r.qd, f_h=r.f_h + self.extra_force)

    def write(self, tau: Any) -> None:
        self.inner.write(tau)

    def enable(self) -> None:
        self.inner.enable()

    def disable(self) -> None:
        self.inner.disable()

    @property
    def enabled(self) -> bool:
        return self.inner.enabled
