"""The rig's measured joint friction: validation, and the property the law relies on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.arm import JointFriction

speeds = st.floats(-5.0, 5.0)


@given(
    st.tuples(speeds, speeds),
    st.tuples(speeds, speeds),
    st.floats(0.0, 2.0),
    st.floats(0.0, 2.0),
    st.floats(1e-4, 1.0),
)
def test_the_part_the_feed_forward_leaves_dissipates(
    qd: tuple[float, float], qd_r: tuple[float, float], fv: float, fc: float, eps: float
) -> None:
    """``sᵀ(F(q̇) − F(q̇_r)) ≥ 0`` with ``s = q̇ − q̇_r``: every joint's friction increases
    with its speed, so feeding the model forward at ``q̇_r`` leaves a passive remainder."""
    f = JointFriction((fv, 0.5 * fv), (fc, 2.0 * fc), eps)
    v, vr = np.array(qd), np.array(qd_r)
    assert float((v - vr) @ (f.torque(v) - f.torque(vr))) >= -1e-12


def test_torque_by_hand() -> None:
    f = JointFriction((0.3, 0.2), (0.4, 0.25), 0.01)
    tau = f.torque([0.5, -0.02])
    assert tau[0] == pytest.approx(0.15 + 0.4 * math.tanh(50.0))
    assert tau[1] == pytest.approx(-0.004 - 0.25 * math.tanh(2.0))
    assert np.allclose(f.scaled(0.5).torque([0.5, -0.02]), 0.5 * tau)


@pytest.mark.parametrize(
    ("viscous", "coulomb", "v_eps", "match"),
    [
        ((0.3,), (0.4, 0.2), 0.01, "one entry per joint"),
        ((-0.1, 0.2), (0.4, 0.2), 0.01, "viscous"),
        ((0.1, 0.2), (math.nan, 0.2), 0.01, "coulomb"),
        ((0.1, 0.2), (0.4, 0.2), 0.0, "v_eps"),
    ],
)
def test_bad_models_are_refused(
    viscous: tuple[float, ...], coulomb: tuple[float, ...], v_eps: float, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        JointFriction(viscous, coulomb, v_eps)
