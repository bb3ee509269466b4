"""The HIL bench simulates an XY gantry (issue 21): the example gantry file's CiA 402 drives
and Net F/T in a process of their own, over the simulated gantry plant, under the real
runtime: homed, a session streams at the file's rate, follows the path, and its status says
it is a gantry with the file's reach."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from controller.hardware.driver import NotReady
from controller.hardware.rigfile import EXAMPLES, RigFile, parse_rig_file
from controller.hardware.run import HardwareSetup, open_hardware
from controller.protocol import Command
from controller.runtime.link import Sender
from tests.hardware.conftest import hil_node
from tests.waiting import wait_for

pytestmark = pytest.mark.slow

XY = EXAMPLES / "xy-gantry.toml"


def xy_rig() -> RigFile:
    """The example gantry with the bench's timing margins (hil-two-link.toml's): this
    loaded test machine is not real time, and the devices' reactions are tested elsewhere."""
    text = XY.read_text()
    for old, new in (
        ("controller_node_id = 127", "controller_node_id = 127\nconsumer_ms = 5000"),
        ("counts_per_torque = 1000000.0", "counts_per_torque = 1000000.0\nstale_ticks = 200"),
        ("stop_category = 1", "stop_category = 1\nwatchdog_s = 2.0"),
    ):
        assert old in text, old
        text = text.replace(old, new, 1)
    return parse_rig_file(text, source="hil-xy", base_dir=EXAMPLES)


@pytest.fixture
def xy_bench() -> Iterator[Callable[..., HardwareSetup]]:
    opened: list[HardwareSetup] = []

    def make(**options: Any) -> HardwareSetup:
        setup = open_hardware(xy_rig(), simulate=True, process=True, **options)
        opened.append(setup)
        return setup

    yield make
    for setup in opened:
        setup.close()


def test_a_session_on_the_xy_bench_streams_and_follows_the_path(
    xy_bench: Callable[..., HardwareSetup],
) -> None:
    setup = xy_bench(home=True)  # incremental encoders: the drives home themselves first
    host = setup.bench_process
    assert host is not None
    with hil_node(setup) as node:
        status = Sender(node.core, None, node.loop).status()  # type: ignore[arg-type]
        assert status.kinematics == "xy" and status.arm is None
        assert status.workspace == (-0.25, 0.25, 0.25, 0.65)  # the file's [workspace]
        node.core.submit_command(Command(command_id="s", kind="start", session_id="hil-xy"))
        wait_for(lambda: node.core.running, timeout=30.0)
        first, start_hand = node.core.session_first_seq, host.hand()
        assert first is not None
        wait_for(lambda: node.core.seq - first > 3000, timeout=120.0)
        assert node.core.running, node.core.stop_reason
        last = node.core.seq - 1
        assert host.call("counters")["steps"] > 3000
        assert np.linalg.norm(host.hand() - start_hand) > 1e-2  # the carriages moved
    frames = node.core.replay(first, last, "hil-xy")
    samples = np.concatenate([f.samples for f in frames])
    seqs = samples["seq"].tolist()  # the frames sent (the newest one was still filling)
    assert seqs == list(range(first, first + len(seqs))) and len(seqs) > last - first - 50
    error = np.linalg.norm(samples["x"].astype(float) - samples["x_des"].astype(float), axis=1)
    rms = float(np.sqrt(np.mean(error**2)))
    print(f"xy bench: {samples.size} samples, RMS {rms * 100:.2f} cm")
    assert rms < node.core.params.a_h + 0.01  # within the free region, as the law allows
    assert np.max(np.abs(samples["tau"])) > 0.5  # the law did push (N)


def test_the_xy_bench_is_not_homed_until_asked(xy_bench: Callable[..., HardwareSetup]) -> None:
    with pytest.raises(NotReady, match="not homed"):
        xy_bench()
