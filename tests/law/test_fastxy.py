"""The compiled gantry step (controller/law/fastxy.py) against the general law on XYGantry:
equal to rounding error over random states, its stop damping, its faults."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm import JointFriction
from controller.arm.xy import XYGantry, XYParams
from controller.law import Desired, LawParams, LawState, control_step, damping_torque
from controller.law.fast2dof import (
    FAULT_NONE,
    FAULT_NONFINITE,
    N_OUT,
    OUT_FAULT,
    OUT_QDDR,
    OUT_QDR,
    OUT_REGION,
    OUT_SECTOR,
    OUT_X,
)
from controller.law.fastxy import damping_xy, pack_xy, step_xy

CLINICAL = LawParams(
    a_h=0.02, a=1000.0, k1=6000.0, h_t=0.01, K_s=(300.0, 125.0), torque_limit=(150.0, 100.0)
)
ORIGIN = (0.0, 0.45)

gantries = st.builds(
    XYParams,
    mass_x=st.floats(2.0, 12.0),
    mass_y=st.floats(1.0, 6.0),
    viscous_x=st.floats(0.0, 20.0),
    viscous_y=st.floats(0.0, 20.0),
    scale=st.tuples(st.floats(0.5, 2.0), st.sampled_from([1.0, -1.0, 0.7])),
    origin=st.tuples(st.floats(-0.2, 0.2), st.floats(0.3, 0.6)),
)
frictions = st.one_of(
    st.none(),
    st.builds(
        JointFriction,
        st.tuples(st.floats(0.0, 20.0), st.floats(0.0, 20.0)),
        st.tuples(st.floats(0.0, 5.0), st.floats(0.0, 5.0)),
        st.floats(1e-3, 0.1),
    ),
)


def _state(
    gantry: XYGantry, t: float, r: float, angle: float, v: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, Desired]:
    """The hand ``r`` m from a point of a 10 cm circle (phase ``1.3 t``), moving at ``v``."""
    c, s = math.cos(1.3 * t), math.sin(1.3 * t)
    centre = np.array(ORIGIN)
    d = Desired(
        centre + 0.1 * np.array([c, s]),
        0.13 * np.array([-s, c]),
        -0.169 * np.array([c, s]),
    )
    x = d.x + r * np.array([math.cos(angle), math.sin(angle)])
    return gantry.ik(x), np.array(v), d


@settings(max_examples=300, deadline=None)
@given(
    gantries,
    st.tuples(
        st.floats(0.0, 10.0),
        st.floats(0.0, 0.12),
        st.floats(0.0, 2 * math.pi),
        st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    ),
    st.tuples(st.floats(-60.0, 60.0), st.floats(-60.0, 60.0)),
    st.floats(0.5, 1.5),
    st.floats(0.0, 0.05),
    st.floats(20.0, 200.0),
    st.one_of(st.just(6000.0), st.floats(2000.0, 30000.0)),
    frictions,
    st.floats(0.0, 2.0),
)
def test_compiled_gantry_step_equals_the_general_law(
    params_xy: XYParams,
    state: tuple[float, float, float, tuple[float, float]],
    force: tuple[float, float],
    theta_scale: float,
    a_h: float,
    force_limit: float,
    k1: float,
    friction: JointFriction | None,
    deadzone: float,
) -> None:
    """Torque, q̇_r, q̈_r, θ̂ (projected onto the box, outside the dead-zone or in it), the
    region and the sector agree, also in the force cap's band and with friction fed forward."""
    params = CLINICAL.replace(a_h=a_h, force_limit=force_limit, k1=k1)
    gantry = XYGantry(params_xy)
    q, qd, d = _state(gantry, *state)
    f_h = np.array(force)
    theta = gantry.theta() * theta_scale  # may lie outside the box: the projection acts
    pset = params_xy.plausible_set(deadzone=deadzone)
    result = control_step(
        params, gantry, q, qd, f_h, d, LawState(theta), 1e-3, pset, friction=friction
    )
    inp = np.concatenate([q, qd, f_h, d.x, d.xd, d.xdd])
    theta_fast = theta.copy()
    out = np.zeros(N_OUT)
    step_xy(pack_xy(params, params_xy, pset, friction=friction), inp, theta_fast, 1e-3, out)
    assert out[OUT_FAULT] == FAULT_NONE
    scale = 1.0 + np.max(np.abs(result.tau))
    assert np.allclose(out[0:2], result.tau, rtol=1e-9, atol=1e-10 * scale)
    assert np.allclose(out[OUT_QDR : OUT_QDR + 2], result.ref.qd_r, rtol=1e-9, atol=1e-12)
    assert np.allclose(out[OUT_QDDR : OUT_QDDR + 2], result.ref.qdd_r, rtol=1e-9, atol=1e-9)
    assert np.allclose(out[OUT_X : OUT_X + 2], result.ref.x, rtol=0, atol=1e-12)
    assert np.allclose(theta_fast, result.state.theta_hat, rtol=1e-12, atol=1e-12)
    assert int(out[OUT_REGION]) == result.region.code
    assert int(out[OUT_SECTOR]) == result.sector.code


@settings(max_examples=200, deadline=None)
@given(
    gantries,
    st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)),
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    st.tuples(st.floats(-300.0, 300.0), st.floats(-300.0, 300.0)),
    st.booleans(),
)
def test_gantry_stop_damping_is_the_general_one(
    params_xy: XYParams,
    q: tuple[float, float],
    qd: tuple[float, float],
    force: tuple[float, float],
    cancel: bool,
) -> None:
    """``−K_s q̇ + Y(q, q̇, 0, 0) θ̂``, plus ``−Sᵀ f_h`` capped at the force limit when
    cancelling, clipped at the force limits of the motors."""
    params = CLINICAL
    gantry = XYGantry(params_xy)
    theta = gantry.theta()
    inp = np.zeros(12)
    inp[0:6] = (*q, *qd, *force)
    f = -np.array(force)
    if np.linalg.norm(f) > params.force_limit:
        f *= params.force_limit / np.linalg.norm(f)
    expected = damping_torque(params, gantry, np.array(q), np.array(qd), theta)
    if cancel:
        limit = np.asarray(params.gains_for(2)[1])
        unclipped = -np.asarray(params.K_s) * np.array(qd) + gantry.jacobian(np.zeros(2)).T @ f
        expected = np.clip(unclipped, -limit, limit)
    got = damping_xy(pack_xy(params, params_xy), inp, theta, cancel)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_a_non_finite_input_faults_with_zero_force() -> None:
    params_xy = XYParams(origin=ORIGIN)
    packed = pack_xy(CLINICAL, params_xy)
    theta = params_xy.theta()
    for slot in range(13):
        inp = np.array([0.01, 0.02, 0.1, 0.0, 3.0, 1.0, 0.0, 0.45, 0.1, 0.0, 0.0, 0.0])
        th = theta.copy()
        if slot < 12:
            inp[slot] = math.nan
        else:
            th[1] = math.inf
        before = th.copy()
        out = np.full(N_OUT, 7.0)
        step_xy(packed, inp, th, 1e-3, out)
        assert out[OUT_FAULT] == FAULT_NONFINITE
        assert out[0] == 0.0 and out[1] == 0.0
        np.testing.assert_array_equal(th, before)
        t0, t1 = damping_xy(packed, inp, th, True)
        assert math.isfinite(t0) and math.isfinite(t1)
