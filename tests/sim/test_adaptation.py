"""The adaptive law adapts: an arm heavier or lighter than the nominal one, realistic rig.

A passive patient at ``a_h = 0`` (paper test i) on the realistic plant (friction, noise,
actuator limits), the true arm 1.9× heavier (masses and inertias, centres of mass ×1.25) or
0.55× lighter (×0.75) than the nominal arm the controller starts from; both lie inside the
plausible set. The law feeds the rig's measured friction forward and adapts outside the
noise-sized dead-zone (``docs/control-law.md``, adaptation). The first version froze ``θ̂``
at nominal on the 8 s circle and drove ``θ̂₂`` of the heavy arm to its lower bound on the
3 s circle.

Which components a path excites is read from its information matrix ``R = mean YᵀY`` over a
lap (``Y`` the regressor of the desired motion, inertial columns): on the 3 s circle every
inertial entry is excited; the 8 s circle carries 50 times less information, which at the
default gain ``L = 0.5`` the estimate takes hours to use, so there the test asks that the
information-weighted error shrinks and nothing moves to a bound.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.arm.planar2 import TwoLinkArm, TwoLinkParams
from controller.paths.trajectories import Circle
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.plant import PlantParams
from controller.sim.scenarios import (
    NOMINAL_ARM,
    SCENARIOS,
    SimResult,
    scenario_params,
    simulate,
)

EVERY = 100  # one log row per 0.1 s
MINUTES = 10.0


def _arm(mass: float, com: float) -> TwoLinkParams:
    a = NOMINAL_ARM
    return replace(
        a,
        m1=a.m1 * mass,
        m2=a.m2 * mass,
        I1=a.I1 * mass,
        I2=a.I2 * mass,
        lc1=a.lc1 * com,
        lc2=a.lc2 * com,
    )


HEAVY = _arm(1.9, 1.25)
LIGHT = _arm(0.55, 0.75)
ARMS = {"heavy": HEAVY, "light": LIGHT}


def _run(true: TwoLinkParams, period: float, *, theta0: np.ndarray | None = None) -> SimResult:
    params = scenario_params(SCENARIOS["assistive"])
    if theta0 is not None:
        params = params.replace(L=(0.0,))  # θ̂ held where it starts
    return simulate(
        params,
        Circle(period=period),
        pt.Passive(),
        duration=MINUTES * 60.0,
        plant=PlantParams(arm=true),
        theta0=theta0,
        log_every=EVERY,
    )


def _rms_last(result: SimResult, seconds: float = 120.0) -> float:
    t, r = result.log[:, L.C_T], result.log[:, L.C_R]
    return float(np.sqrt(np.mean(r[t >= t[-1] - seconds] ** 2)))


def _information(period: float) -> np.ndarray:
    """``mean YᵀY`` of the inertial columns over one lap of the desired motion."""
    arm = TwoLinkArm(NOMINAL_ARM)
    dt = 1e-3
    sample = Circle(period=period).sample(np.arange(20.0, 20.0 + period, dt))
    q = np.array([arm.ik(x) for x in sample.x])
    qd = np.gradient(q, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    Y = np.array([arm.regressor(a, b, b, c)[:, :3] for a, b, c in zip(q, qd, qdd, strict=True)])
    return np.asarray(np.einsum("nki,nkj->ij", Y, Y) / len(Y), dtype=np.float64)


def _inside_box(theta: np.ndarray) -> bool:
    pset = NOMINAL_ARM.plausible_set()
    lo, hi = np.array(pset.low[:3]), np.array(pset.high[:3])
    margin = 0.02 * (hi - lo)
    return bool(np.all(theta[:3] > lo + margin) and np.all(theta[:3] < hi - margin))


def test_the_three_second_circle_excites_every_inertial_entry() -> None:
    """The premise of the tests below, from the path alone: on the 3 s circle each inertial
    entry carries information of its own (the conditional information ``1/(R⁻¹)ᵢᵢ``), about
    50 times what the 8 s circle gives it."""
    fast, slow = _information(3.0), _information(8.0)
    own_fast = 1.0 / np.diag(np.linalg.inv(fast))
    own_slow = 1.0 / np.diag(np.linalg.inv(slow))
    assert np.all(own_fast > 0.2)
    assert np.all(own_fast / own_slow > 40.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["heavy", "light"])
def test_estimate_converges_on_the_three_second_circle(name: str) -> None:
    true = ARMS[name]
    pset = NOMINAL_ARM.plausible_set()
    assert pset.contains(true.theta())  # "within the box"
    result = _run(true, 3.0)
    assert result.stop_reason == "none"
    theta = result.log[-1, L.C_TH : L.C_TH + 5]
    want, nominal = true.theta(), NOMINAL_ARM.theta()
    # Every excited (inertial) entry is closer to the truth than nominal, and near it.
    assert np.all(np.abs(theta[:3] - want[:3]) < np.abs(nominal[:3] - want[:3]))
    assert np.all(np.abs(theta[:3] - want[:3]) < 0.05 * want[:3]), theta
    assert _inside_box(theta)  # none at a bound (none of the true values is)
    # The gravity terms have a zero regressor on a horizontal rig: untouched.
    np.testing.assert_array_equal(theta[3:], nominal[3:])
    # Tracking: far better than the first version even with θ̂ = true; most of the way from
    # θ̂ = nominal held to θ̂ = true held under the same law.
    adaptive = _rms_last(result)
    at_true = _rms_last(_run(true, 3.0, theta0=true.theta()))
    at_nominal = _rms_last(_run(true, 3.0, theta0=nominal))
    print(
        f"\n{name}, 3 s circle, θ̂ after {MINUTES:g} min {np.array2string(theta[:3], precision=3)}"
        f" (true {np.array2string(want[:3], precision=3)}); RMS over the last 2 min: adaptive "
        f"{adaptive * 1e3:.2f} mm, θ̂ = true {at_true * 1e3:.2f} mm, θ̂ = nominal "
        f"{at_nominal * 1e3:.2f} mm"
    )
    assert (at_nominal - adaptive) > 0.6 * (at_nominal - at_true)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["heavy", "light"])
def test_estimate_moves_toward_the_truth_on_the_eight_second_circle(name: str) -> None:
    true = ARMS[name]
    result = _run(true, 8.0)
    assert result.stop_reason == "none"
    theta = result.log[:, L.C_TH : L.C_TH + 5]
    want, nominal = true.theta(), NOMINAL_ARM.theta()
    R = _information(8.0)
    err0, err = nominal[:3] - want[:3], theta[-1, :3] - want[:3]
    ratio = float(np.sqrt(err @ R @ err / (err0 @ R @ err0)))
    print(f"\n{name}, 8 s circle: information-weighted error {ratio:.3f} of nominal's")
    assert ratio < 0.85
    # The two best-excited entries are closer; nothing is at a bound at any time.
    assert np.all(np.abs(err[:2]) < np.abs(err0[:2]))
    assert all(_inside_box(row) for row in theta)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["heavy", "light"])
def test_estimate_started_at_the_truth_stays_there(name: str) -> None:
    """No bias: with the friction fed forward nothing walks ``θ̂`` away from the truth (the
    first version's estimate, started at the truth, left it within minutes)."""
    true = ARMS[name]
    params = scenario_params(SCENARIOS["assistive"])
    result = simulate(
        params,
        Circle(period=3.0),
        pt.Passive(),
        duration=MINUTES * 60.0,
        plant=PlantParams(arm=true),
        theta0=true.theta(),
        log_every=EVERY,
    )
    theta = result.log[:, L.C_TH : L.C_TH + 3]
    # Sensor noise moves it a little (the light arm's θ̂₁ by at most 3.4 %, 0.002 kg·m²).
    assert np.all(np.abs(theta - true.theta()[:3]) < 0.05 * true.theta()[:3])
