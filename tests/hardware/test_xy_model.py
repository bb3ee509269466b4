"""The XY gantry's ArmModel (controller/arm/xy.py): constant inertia, a scaled identity
Jacobian, the regressor of the moving masses and viscous friction; the general law runs on
it and brings the hand back to the path."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm.xy import XYGantry, XYParams
from controller.law import LawParams
from controller.law.step import Desired, LawState, control_step

finite = st.floats(-5.0, 5.0, allow_nan=False)
vec = st.tuples(finite, finite).map(np.array)


@settings(max_examples=60, deadline=None)
@given(q=vec, qd=vec, qd_r=vec, qdd_r=vec, scale=st.tuples(st.floats(0.5, 2), st.floats(-2, -0.5)))
def test_regressor_is_the_dynamics(
    q: np.ndarray, qd: np.ndarray, qd_r: np.ndarray, qdd_r: np.ndarray, scale: tuple[float, float]
) -> None:
    arm = XYGantry(XYParams(mass_x=7.0, mass_y=2.0, viscous_x=9.0, viscous_y=4.0, scale=scale))
    left = arm.regressor(q, qd, qd_r, qdd_r) @ arm.theta()
    right = arm.mass(q) @ qdd_r + arm.coriolis(q, qd) @ qd_r + arm.gravity(q) + arm.friction(qd_r)
    assert np.allclose(left, right)
    assert np.allclose(arm.ik(arm.fk(q)), q)
    h = 1e-6
    numeric = np.column_stack(
        [(arm.fk(q + h * e) - arm.fk(q - h * e)) / (2 * h) for e in np.eye(2)]
    )
    assert np.allclose(arm.jacobian(q), numeric, atol=1e-6)
    assert np.allclose(arm.jacobian(q), np.diag(scale))


def test_hand_worked_values_and_plausible_set() -> None:
    arm = XYGantry(
        XYParams(mass_x=6.0, mass_y=2.5, viscous_x=8.0, viscous_y=5.0, origin=(0.0, 0.45))
    )
    assert np.allclose(arm.fk(np.array([0.1, -0.05])), [0.1, 0.40])
    assert np.allclose(arm.mass(np.zeros(2)), [[6.0, 0.0], [0.0, 2.5]])
    box = arm.plausible_set()
    assert box.low == (3.0, 1.25, 0.0, 0.0) and box.high == (12.0, 5.0, 24.0, 15.0)
    with pytest.raises(ValueError, match="mass_y"):
        XYParams(mass_y=0.0)


def test_the_general_law_brings_the_gantry_back_to_the_path() -> None:
    """A gantry 5 cm off a still desired point, no human force: the law's restoring force
    points back and the simulated gantry (its own masses, friction) moves towards it."""
    true = XYGantry(XYParams(mass_x=7.0, mass_y=3.0, viscous_x=10.0, viscous_y=6.0))
    model = XYGantry(XYParams())
    params = LawParams(a_h=0.0, a=100.0, k1=300.0)
    q, qd = np.array([0.05, 0.0]), np.zeros(2)
    state = LawState(model.theta())
    desired = Desired(np.zeros(2), np.zeros(2), np.zeros(2))
    dt = 1e-3
    first = None
    for _ in range(4000):
        out = control_step(params, model, q, qd, np.zeros(2), desired, state, dt)
        tau = out.tau
        if first is None:
            first = tau.copy()
        qdd = np.linalg.solve(true.mass(q), tau - true.friction(qd))
        qd = qd + dt * qdd
        q = q + dt * qd
        state = out.state
    assert first is not None and first[0] < 0.0  # pushed back towards x = 0
    assert abs(q[0]) < 0.6 * 0.05 and abs(q[1]) < 1e-6  # closer, and only along x
    assert np.linalg.norm(qd) < 0.05
