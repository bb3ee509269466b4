"""Speed of the law and the simulator, measured on this machine (``rehab bench``)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from controller.arm.planar2 import TwoLinkArm
from controller.law import Desired, LawParams, LawState, control_step
from controller.law.fast2dof import N_IN, N_OUT, pack, step2
from controller.law.presets import SIM_DEFAULT
from controller.paths.trajectories import Circle
from controller.sim import patients as pt
from controller.sim.scenarios import simulate


def _median_us(fn: Callable[[], None], calls: int, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter_ns() - start) / calls / 1000.0)
    return statistics.median(samples)


def bench_law(params: LawParams | None = None) -> dict[str, float]:
    """Median microseconds per control step: compiled 2-DOF path (called from Python, as the
    runtime calls it) and the general numpy path."""
    params = params or SIM_DEFAULT.replace(a_h=0.03)
    arm = TwoLinkArm()
    q = arm.ik(np.array([0.12, 0.47]))
    qd = np.array([0.2, -0.1])
    fh = np.array([2.0, 1.0])
    desired = Desired(np.array([0.1, 0.45]), np.array([0.0, 0.08]), np.array([-0.06, 0.0]))
    state = LawState(arm.theta())
    packed = pack(params, arm.params)
    inp = np.concatenate([q, qd, fh, desired.x, desired.xd, desired.xdd])
    assert inp.shape == (N_IN,)
    theta = arm.theta()
    out = np.zeros(N_OUT)
    step2(packed, inp, theta, 1e-3, out)  # compile outside the timing

    def fast() -> None:
        step2(packed, inp, theta, 1e-3, out)

    def general() -> None:
        control_step(params, arm, q, qd, fh, desired, state, 1e-3)

    return {
        "control_step_us_2dof": _median_us(fast, 20000, 7),
        "control_step_us_general": _median_us(general, 500, 5),
    }


def bench_sim(duration: float = 60.0) -> dict[str, float]:
    """Microseconds per simulated control period and the real-time factor of a ``duration``
    second run (perpendicular push on a circle, friction, noise, 2 RK4 substeps)."""
    params = SIM_DEFAULT.replace(a_h=0.03)
    patient = pt.Push(direction="perpendicular", magnitude=5.0, start=1.0)
    simulate(params, Circle(), patient, duration=1.0)  # compile outside the timing
    walls = []
    for _ in range(3):
        start = time.perf_counter()
        simulate(params, Circle(), patient, duration=duration)
        walls.append(time.perf_counter() - start)
    wall = statistics.median(walls)
    return {
        "sim_step_us": wall / (duration / 1e-3) * 1e6,
        "sim_realtime_factor": duration / wall,
        "sim_duration_s": duration,
    }


def run_all(runtime_seconds: float = 60.0) -> dict[str, Any]:
    """Every benchmark of the law, the simulator and the runtime, as one JSON-ready dict
    (``runtime_seconds = 0`` skips the runtime). Below 60 s the simulator run and the
    platform figures shrink with it (``--runtime-seconds 10``: about a minute and a half in
    all, for a quick look; 60 s for the figures of record)."""
    from controller.runtime.bench import machine_reference

    out: dict[str, Any] = machine_reference()
    out.update(bench_law())
    quick = min(1.0, max(runtime_seconds, 10.0) / 60.0)
    out.update(bench_sim(60.0 * quick))
    if runtime_seconds > 0:
        from controller.runtime.bench import bench_rates, platform_jitter, spin_sweep, tick_work

        out.update(tick_work())
        out.update(platform_jitter(5.0 * quick))
        out.update(spin_sweep(max(1.0, 2.0 * quick)))
        out.update(bench_rates(runtime_seconds))
    return out
