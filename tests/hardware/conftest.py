"""The HIL bench for tests: the rig file, its simulated devices, a controller over them."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from controller.hardware.rigfile import EXAMPLES, RigFile, parse_rig_file
from controller.hardware.run import HardwareSetup, open_hardware, runtime_limits
from controller.runtime.node import RigNode
from tests.server.conftest import (  # noqa: F401 (the server's database fixtures, for the API tests)
    _drop_postgres_template,
    database_url,
    fast_password_hashing,
)

HIL = EXAMPLES / "hil-two-link.toml"


def hil_rig(*replacements: tuple[str, str]) -> RigFile:
    """The bench's rig file with text replacements (each must occur)."""
    text = HIL.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    return parse_rig_file(text, source="hil", base_dir=EXAMPLES)


def hil_node(
    setup: HardwareSetup, *, endpoint: str | None = None, journal: Path | None = None, **limits: Any
) -> RigNode:
    """A controller over the bench's devices, limits from the rig file (a test machine is
    not real time: a long overrun streak does not fault the rig here)."""
    return RigNode(
        setup.rig_file.rig.id,
        setup.rig,
        limits=runtime_limits(setup.rig_file, overrun_streak=100_000, **limits),
        rate_hz=setup.rig_file.rate_hz,
        listen=[endpoint] if endpoint else [],
        journal_dir=journal,
        loop_options={"switch_hold_s": 0.0},
    )


@pytest.fixture
def bench() -> Iterator[Callable[..., HardwareSetup]]:
    """``bench(rig_file=None, **open_hardware options)``: configured, homed, closed after."""
    opened: list[HardwareSetup] = []

    def make(rig_file: RigFile | None = None, **options: Any) -> HardwareSetup:
        setup = open_hardware(rig_file or HIL, simulate=True, **options)
        opened.append(setup)
        return setup

    yield make
    for setup in opened:
        setup.close()
