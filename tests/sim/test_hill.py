"""Simulated patients obey Hill's force–velocity relation: their force falls with hand speed,
so a patient pushing a stopped robot cannot drive the hand to impossible speeds."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.paths.trajectories import Circle, TrajectorySample
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.plant import human_force
from controller.sim.scenarios import SCENARIOS, scenario_params, simulate

T = np.arange(200) * 1e-3
DESIRED = Circle().sample(T)


@dataclass(frozen=True)
class WithoutHill(pt.PatientModel):
    """The same patient with the force–velocity relation turned off (for comparison)."""

    name: ClassVar[str] = "without-hill"
    inner: pt.PatientModel

    def _drive(
        self, t: np.ndarray, desired: TrajectorySample, rng: np.random.Generator
    ) -> pt.PatientDrive:
        return replace(self.inner.drive(t, desired, rng), hill_speed=math.inf)


def test_hill_factor_shape() -> None:
    v_max = pt.HILL_SPEED
    assert pt.hill_factor(0.0, v_max) == 1.0
    assert pt.hill_factor(-1.0, v_max) == 1.0  # moving against the force
    assert pt.hill_factor(v_max, v_max) == 0.0
    assert pt.hill_factor(2 * v_max, v_max) == 0.0
    # Hill's hyperbola with a/F0 = 0.25: at a quarter of v_max, (1 − ¼)/(1 + 1) = 0.375
    assert math.isclose(pt.hill_factor(0.25 * v_max, v_max), 0.375)
    speeds = np.linspace(0.0, v_max, 50)
    values = [pt.hill_factor(float(v), v_max) for v in speeds]
    assert all(a > b for a, b in itertools.pairwise(values))
    assert pt.hill_factor(3.0, math.inf) == 1.0


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, T.size - 1),
    st.tuples(st.floats(-0.3, 0.3), st.floats(0.2, 0.7)),
    st.tuples(st.floats(-4.0, 4.0), st.floats(-4.0, 4.0)),
    st.sampled_from(["intent", "push", "spike", "spasticity", "tremor"]),
)
def test_compiled_force_equals_reference(
    k: int, x: tuple[float, float], v: tuple[float, float], model: str
) -> None:
    kwargs = {"spike": {"time": 0.05, "duration": 0.1, "magnitude": 100.0}}.get(model, {})
    drive = pt.make_patient(model, **kwargs).drive(T, DESIRED, np.random.default_rng(1))
    fx, fy = human_force(k, x[0], x[1], v[0], v[1], drive.compiled())
    np.testing.assert_allclose([fx, fy], drive.force(k, np.array(x), np.array(v)), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.floats(0.0, 10.0), st.floats(0.0, 2 * math.pi), st.floats(1.0, 300.0))
def test_no_push_survives_the_hill_speed(speed: float, angle: float, magnitude: float) -> None:
    """Along its own direction, a patient's force is 0 at and beyond ``hill_speed``."""
    push = pt.Push(direction="perpendicular", magnitude=magnitude)
    drive = push.drive(T, DESIRED, np.random.default_rng(0))
    k = T.size - 1
    f_rest = drive.force(k, DESIRED.x[k], np.zeros(2))
    unit = f_rest / np.linalg.norm(f_rest)
    f = drive.force(k, DESIRED.x[k], speed * unit)
    along = float(f @ unit)
    if speed >= pt.HILL_SPEED:
        assert along == 0.0
    else:
        assert 0.0 <= along <= float(np.linalg.norm(f_rest)) + 1e-9


def test_held_push_against_a_stopped_robot_stays_slow() -> None:
    """A 140 N push held against the rig: the stop cancels at most 80 N (the force limit) and
    damps; without Hill the remaining 60 N accelerate the hand to metres per second, with it
    the patient's own force fades long before the hand gets fast."""
    params = scenario_params(SCENARIOS["spike"])
    push = pt.Push(direction="perpendicular", magnitude=140.0, start=2.0)
    speeds = {}
    for label, model in (("hill", push), ("none", WithoutHill(push))):
        result = simulate(params, Circle(), model, duration=6.0)
        stopped = result.log[:, L.C_STOPPED] != 0
        assert np.any(stopped), label
        speed = np.hypot(result.log[:, L.C_XD], result.log[:, L.C_XD + 1])
        speeds[label] = float(speed[stopped].max())
    print(
        f"\nlargest hand speed after the stop: Hill {speeds['hill']:.2f} m/s, "
        f"without {speeds['none']:.2f} m/s"
    )
    assert speeds["hill"] < pt.HILL_SPEED
    assert speeds["hill"] < params.speed_limit
    assert speeds["none"] > 2.0 * params.speed_limit  # the artefact the audit saw
