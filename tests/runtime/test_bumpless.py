"""Bumpless by construction: whatever configuration changes arrive, whenever, the torque the
rig is given is continuous (the audit's cases, then a hypothesis property)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from controller.arm.friction import JointFriction
from controller.law.presets import SIM_DEFAULT
from controller.protocol import Command, ConfigAck, ConfigRequest, Exercise, RegionParams
from controller.runtime.core import ControlCore, State
from controller.runtime.exercise import build_trajectory
from controller.runtime.fade import SMOOTHSTEP_SLOPE
from controller.runtime.limits import RuntimeLimits
from controller.runtime.rig import SimulatedRig
from controller.sim import patients as pt
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM

PARAMS = SIM_DEFAULT.replace(a_h=0.03)


class LoggingRig(SimulatedRig):
    """The simulated rig, remembering every torque it was given (N·m)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.log: list[np.ndarray] = []

    def write(self, tau: Any) -> None:
        self.log.append(np.array(tau, dtype=float))
        super().write(tau)

    def steps(self, since: int = 0) -> np.ndarray:
        """Largest per-tick change of either joint's torque, from write ``since`` on."""
        tau = np.array(self.log[max(0, since - 1) :])
        steps: np.ndarray = np.max(np.abs(np.diff(tau, axis=0)), axis=1)
        return steps


def make_core(
    patient: pt.PatientModel | None = None, *, quiet: bool = True, seed: int = 0, **limits: Any
) -> tuple[ControlCore, LoggingRig]:
    plant = (
        PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
        if quiet
        else PlantParams(arm=TRUE_ARM)
    )
    exercise = Exercise()
    rig = LoggingRig(plant, patient or pt.Passive(), build_trajectory(exercise), seed=seed)
    core = ControlCore("rig-b", rig, PARAMS, exercise, limits=RuntimeLimits(**limits))
    core.warm_up()
    rig.enable()
    return core, rig


def start(core: ControlCore) -> None:
    core.submit_command(Command(command_id="start", kind="start", session_id="s-1"))


def change(core: ControlCore, ramp_s: float, **params: float) -> None:
    region = RegionParams.model_validate(params)
    core.submit_config(ConfigRequest(request_id=f"r{core.ticks}", params=region, ramp_s=ramp_s))


def _chained(delay_ms: int | None, first_ramp: float, **first: float) -> float:
    core, rig = make_core()
    start(core)
    for _ in range(4000):
        core.tick()
    mark = len(rig.log)
    change(core, first_ramp, **first)
    if delay_ms is not None:
        for _ in range(delay_ms):
            core.tick()
        change(core, 2.0, a_h=0.001)
    for _ in range(3000):
        core.tick()
    assert core.state is State.RUNNING
    return float(rig.steps(mark).max())


@pytest.mark.parametrize("delay_ms", [100, 250, 500])
def test_a_second_change_inside_a_ramp_blends_from_the_applied_torque(delay_ms: int) -> None:
    """The audit: a_h 0.03 → 0 over 2 s, then 0 → 0.001 inside the ramp (before: 14.8 /
    13.2 / 6.1 N·m in one tick)."""
    step = _chained(delay_ms, 2.0, a_h=0.0)
    print(f"a_h 0.03→0 (2 s), 0→0.001 after {delay_ms} ms: largest step {step:.3f} N·m")
    assert step < 0.05


@pytest.mark.parametrize("k1", [None, 30000.0])
def test_ramp_s_zero_cannot_make_a_step(k1: float | None) -> None:
    """The audit: ramp_s = 0 on the wire (before: 15.2 N·m on the default rig, 40 N·m with
    k1 = 30000). The fade's length has a floor from the size of the change."""
    core, rig = make_core()
    start(core)
    for _ in range(4000):
        core.tick()
    mark = len(rig.log)
    extra = {} if k1 is None else {"k1": k1}
    change(core, 0.0, a_h=0.0, **extra)
    for _ in range(100):  # the fade only: the law with k1 = 30000 kinks later (see below)
        core.tick()
    steps = rig.steps(mark)
    print(f"ramp_s = 0, a_h 0.03→0, k1 = {k1}: largest step {steps.max():.3f} N·m")
    rate = core.limits.torque_rate * core.dt
    assert steps.max() <= rate + 0.05
    assert steps[0] < 1e-9  # the first tick applies exactly the torque of the one before


class UncompensatedRig(LoggingRig):
    """The logging rig with its friction unknown to the law (the audit's rig: the hand lags
    the path, 2-3 cm into the free band)."""

    @property
    def friction(self) -> JointFriction | None:
        return None


def test_the_fade_length_follows_the_size_of_the_change() -> None:
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    exercise = Exercise()
    rig = UncompensatedRig(plant, pt.Passive(), build_trajectory(exercise))
    core = ControlCore("rig-b", rig, PARAMS, exercise)
    core.warm_up()
    rig.enable()
    start(core)
    for _ in range(4000):
        core.tick()
    before = rig.log[-1].copy()
    change(core, 0.0, a_h=0.0)
    core.tick()
    blend = core._blend
    assert blend is not None
    size = float(np.max(np.abs(blend.offset)))
    assert size > 5.0  # the audit's change: the new law wants ~15 N·m more
    assert blend.ticks == math.ceil(SMOOTHSTEP_SLOPE * size / core.limits.torque_rate / core.dt)
    assert np.allclose(rig.log[-1], before)


_PARAM = st.one_of(
    st.fixed_dictionaries({"a_h": st.floats(0.0, 0.05)}),
    st.fixed_dictionaries({"k1": st.floats(1000.0, 10000.0)}),
    st.fixed_dictionaries({"beta": st.floats(0.2, 1.2)}),
    st.fixed_dictionaries({"w_s": st.floats(0.005, 0.05)}),
    st.fixed_dictionaries({"a_h": st.floats(0.0, 0.05), "k1": st.floats(1000.0, 10000.0)}),
)
_CHANGE = st.tuples(
    st.integers(1, 1500),  # ticks after the previous change
    st.one_of(st.just(0.0), st.floats(0.0, 3.0)),  # ramp_s
    _PARAM,
)


@settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    phases=(Phase.explicit, Phase.generate),  # a shrink costs minutes of simulation
    suppress_health_check=[HealthCheck.too_slow],
)
@given(changes=st.lists(_CHANGE, min_size=1, max_size=6), seed=st.integers(0, 3))
def test_any_sequence_of_changes_keeps_the_torque_continuous(
    changes: list[tuple[int, float, dict[str, float]]], seed: int
) -> None:
    """Random changes at random ticks of a running session on the simulated rig (a patient
    with intent; sensor noise off, which alone moves the torque by up to 0.8 N·m a tick):
    the largest per-tick torque step stays ≤ 0.5 N·m (0.0035 N·m without any change)."""
    core, rig = make_core(pt.IntentFollowing(), seed=seed)
    start(core)
    for _ in range(1500):
        core.tick()
    mark = len(rig.log)
    accepted = 0
    for wait, ramp_s, params in changes:
        change(core, ramp_s, **params)
        for _ in range(wait):
            core.tick()
        accepted += sum(1 for m in _drain(core) if isinstance(m, ConfigAck) and m.accepted)
    for _ in range(500):
        core.tick()
    assert core.state is State.RUNNING, core.stop_reason
    assert accepted >= 1
    assert rig.steps(mark).max() <= 0.5


def _drain(core: ControlCore) -> list[object]:
    out = []
    while not core.outbox.empty():
        out.append(core.outbox.get())
    return out
