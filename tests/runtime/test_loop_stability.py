"""Only parameters stable at the rig's loop rate are accepted, and whatever is accepted keeps
the torque's change within 2 N·m a tick and 2 000 N·m/s (issue 19, item 2): the rig refuses
an unstable gain or fade-out in words, and a hypothesis run draws accepted parameters and
rates through the audit's scenarios (60 N push, 300 N spike, random live changes)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from controller.arm.planar2 import TwoLinkParams
from controller.law import LawParams, ParameterError
from controller.law.loop import loop_problems
from controller.law.presets import SIM_DEFAULT
from controller.paths.trajectories import TrajectorySample
from controller.protocol import Command, ConfigAck, ConfigRequest, Exercise, RegionParams
from controller.runtime.core import ControlCore
from controller.runtime.exercise import build_trajectory
from controller.sim import patients as pt
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM
from tests.runtime.test_bumpless import LoggingRig
from tests.runtime.test_stops import Push

NOMINAL = tuple(float(v) for v in TwoLinkParams().theta()[:3])


@dataclass(frozen=True)
class Spike(pt.PatientModel):
    """A half-sine force spike of ``force`` N lasting ``width`` s from ``at``, at 45°."""

    name: ClassVar[str] = "spike"
    force: float = 300.0
    at: float = 1.5
    width: float = 0.1

    def _drive(
        self, t: np.ndarray, desired: TrajectorySample, rng: np.random.Generator
    ) -> pt.PatientDrive:
        u = np.clip((t - self.at) / self.width, 0.0, 1.0)
        spike = np.where((t >= self.at) & (t <= self.at + self.width), np.sin(np.pi * u), 0.0)
        n = len(t)
        return pt.PatientDrive(
            x_int=desired.x.copy(),
            xd_int=desired.xd.copy(),
            k_int=np.zeros(n),
            d_int=np.zeros(n),
            f_ext=self.force * spike[:, None] * np.array([math.sqrt(0.5), math.sqrt(0.5)]),
            hill_speed=2.5,
        )


def _core(patient: pt.PatientModel, params: LawParams, dt: float) -> tuple[ControlCore, LoggingRig]:
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    exercise = Exercise()
    rig = LoggingRig(plant, patient, build_trajectory(exercise), dt=dt)
    core = ControlCore("rig-l", rig, params, exercise, dt=dt)
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="s", kind="start", session_id="s-1"))
    return core, rig


def _worst(rig: LoggingRig, dt: float) -> tuple[float, float]:
    """The largest per-tick torque change (N·m) and rate (N·m/s) of the whole run."""
    tau = np.array(rig.log)
    step = float(np.max(np.abs(np.diff(tau, axis=0))))
    return step, step / dt


def test_the_rig_refuses_a_gain_that_limit_cycles_at_its_rate() -> None:
    """Before: K_s = 500 was accepted and the torque flipped by up to 50 N·m every tick."""
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    rig = LoggingRig(plant, pt.Passive(), build_trajectory(Exercise()))
    with pytest.raises(ParameterError, match=r"K_s = \(500\) .* unstable at 1 kHz.*at most"):
        ControlCore("rig-l", rig, SIM_DEFAULT.replace(K_s=(500.0,)), Exercise(), dt=1e-3)
    with pytest.raises(ParameterError, match=r"unstable at 100 Hz"):
        ControlCore("rig-l", rig, SIM_DEFAULT, Exercise(), dt=1e-2)


def test_a_live_fade_out_that_switches_within_a_tick_is_refused_with_the_reason() -> None:
    core, _ = _core(pt.Passive(), SIM_DEFAULT.replace(a_h=0.03), 1e-3)
    core.tick()
    core.submit_config(ConfigRequest(request_id="w", params=RegionParams(w_s=1e-4), ramp_s=0.0))
    core.submit_config(ConfigRequest(request_id="ok", params=RegionParams(w_s=0.005), ramp_s=0.0))
    core.tick()
    acks = {m.request_id: m for m in _drain(core) if isinstance(m, ConfigAck)}
    assert not acks["w"].accepted and "at least 0.003 m/s" in acks["w"].reason
    assert acks["ok"].accepted and core.params.w_s == 0.005  # the path works: a canary


def _drain(core: ControlCore) -> list[object]:
    out = []
    while not core.outbox.empty():
        out.append(core.outbox.get())
    return out


SCENARIOS = ("push", "spike", "changes")


@pytest.mark.slow
@settings(
    max_examples=14,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    hz=st.sampled_from([500.0, 1000.0, 2000.0, 4000.0]),
    ks=st.floats(0.5, 30.0),
    w_s=st.floats(1e-4, 0.1),
    a_h=st.floats(0.0, 0.06),
    k1=st.floats(1000.0, 30000.0),
    scenario=st.sampled_from(SCENARIOS),
    seed=st.integers(0, 2**16),
)
def test_every_accepted_parameter_set_keeps_the_torque_rate_bounded(
    hz: float, ks: float, w_s: float, a_h: float, k1: float, scenario: str, seed: int
) -> None:
    dt = 1.0 / hz
    params = SIM_DEFAULT.replace(K_s=(ks, 0.6 * ks), w_s=w_s, a_h=a_h, k1=k1)
    assume(loop_problems(params, dt, NOMINAL) == [])
    patient: pt.PatientModel = {
        "push": Push(force=60.0, onset=1.0, ease_at=1.8),
        "spike": Spike(),
        "changes": Push(force=30.0, onset=0.5, direction=(0.0, 1.0)),
    }[scenario]
    core, rig = _core(patient, params, dt)
    rng = np.random.default_rng(seed)
    ticks = round(2.5 / dt)
    changes = (
        set(rng.integers(round(0.5 / dt), ticks, 6).tolist()) if scenario == "changes" else set()
    )
    for i in range(ticks):
        if i in changes:
            region = RegionParams(
                a_h=float(rng.uniform(0.0, 0.06)),
                k1=float(rng.uniform(1000.0, 30000.0)),
                w_s=float(rng.uniform(1e-4, 0.1)),
            )
            ramp = float(rng.choice([0.0, 0.5, 2.0]))
            core.submit_config(ConfigRequest(request_id=f"c{i}", params=region, ramp_s=ramp))
        core.tick()
    step, rate = _worst(rig, dt)
    assert step <= 2.0, (scenario, step)
    assert rate <= 2000.0 + 1e-6, (scenario, rate)
