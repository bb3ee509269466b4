"""What the discrete-time loop accepts (issue 19, item 2): the damping check against the
eigenvalues numpy computes, worked refusals with their reasons, and the rates at which the
product's own parameters are accepted."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm.planar2 import TwoLinkParams
from controller.law import ParameterError
from controller.law.loop import check_loop, damping_rho, loop_problems
from controller.law.presets import SIM_DEFAULT, STAGE_PRESETS

NOMINAL = tuple(float(v) for v in TwoLinkParams().theta()[:3])


@settings(max_examples=200, deadline=None)
@given(
    k0=st.floats(0.01, 500.0),
    k1=st.floats(0.01, 500.0),
    hz=st.floats(100.0, 4000.0),
    scale=st.floats(0.3, 3.0),
)
def test_damping_rho_is_the_largest_eigenvalue_over_the_elbow(
    k0: float, k1: float, hz: float, scale: float
) -> None:
    t1, t2, t3 = (scale * v for v in NOMINAL)
    worst = 0.0
    for q2 in np.linspace(0.0, math.pi, 181):
        c = math.cos(q2)
        M = np.array([[t1 + 2 * t3 * c, t2 + t3 * c], [t2 + t3 * c, t2]])
        worst = max(
            worst, float(np.linalg.eigvals(np.linalg.solve(M, np.diag([k0, k1]))).real.max())
        )
    assert damping_rho((k0, k1), 1.0 / hz, (t1, t2, t3)) == pytest.approx(worst / hz, rel=1e-9)


def test_hand_worked_rho_of_the_straight_arm() -> None:
    """Straight arm (c = 1), K_s = k·I: M = [[θ₁+2θ₃, θ₂+θ₃], [θ₂+θ₃, θ₂]] = [[1.035, 0.355],
    [0.355, 0.155]] for the nominal arm; det 0.034400, trace 1.19, so λmin(M) =
    (1.19 − √(1.19² − 4·0.0344))/2 = 0.029648 kg·m² and ρ = k·dt/λmin = 16.87 for k = 500 at
    1 kHz, the largest over the elbow."""
    assert damping_rho((500.0,), 1e-3, NOMINAL) == pytest.approx(16.866, abs=2e-3)


def test_the_audits_gain_is_refused_at_1_khz_with_the_largest_accepted_one() -> None:
    params = SIM_DEFAULT.replace(K_s=(500.0,))
    (reason,) = loop_problems(params, 1e-3, NOMINAL)
    assert reason.startswith("K_s = (500) N·m·s/rad is unstable at 1 kHz")
    assert reason.endswith("at most (29.6)")
    assert loop_problems(SIM_DEFAULT.replace(K_s=(29.6,)), 1e-3, NOMINAL) == []
    assert loop_problems(SIM_DEFAULT.replace(K_s=(29.7,)), 1e-3, NOMINAL) != []
    # the same gain is accepted where the loop is fast enough for it
    assert loop_problems(params, 1.0 / 20_000.0, NOMINAL) == []


def test_the_smallest_w_s_scales_with_the_period() -> None:
    with pytest.raises(ParameterError, match=r"w_s = 0.0001 m/s .* at 1 kHz: at least 0.003"):
        check_loop(SIM_DEFAULT.replace(w_s=1e-4), 1e-3, NOMINAL)
    assert loop_problems(SIM_DEFAULT.replace(w_s=1e-3), 2.5e-4, NOMINAL) == []
    assert loop_problems(SIM_DEFAULT.replace(w_s=1e-3), 1e-3, NOMINAL) != []


@pytest.mark.parametrize("hz", [500.0, 1000.0, 2000.0, 4000.0])
def test_every_stage_is_accepted_at_the_product_rates(hz: float) -> None:
    for stage in STAGE_PRESETS:
        assert loop_problems(stage.params, 1.0 / hz, NOMINAL) == [], stage.code


def test_100_hz_refuses_the_default_gains_in_words() -> None:
    problems = loop_problems(SIM_DEFAULT, 1e-2, NOMINAL)
    assert any(p.startswith("K_s = (10, 6) N·m·s/rad is unstable at 100 Hz") for p in problems)
    assert any(p.startswith("w_s = 0.01 m/s") and "at least 0.03 m/s" in p for p in problems)
