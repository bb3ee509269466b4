"""The control step: fast path vs general path, the analytic q̈_r, the passivity identity,
the safety stop, and the paper's literal target with its singularity guard."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.arm import JointFriction, TwoLinkArm
from controller.law import (
    Desired,
    LawParams,
    LawState,
    Region,
    control_step,
    damping_torque,
    radii,
    reference,
)
from controller.law.fast2dof import N_OUT, OUT_QDDR, OUT_REGION, OUT_SECTOR, pack, step2

ARM = TwoLinkArm()
CLINICAL = LawParams(a_h=0.02, a=1000.0, k1=6000.0, h_t=0.01)
CENTER = np.array([0.0, 0.45])


def circle(t: float, radius: float = 0.1, omega: float = 1.3) -> Desired:
    c, s = math.cos(omega * t), math.sin(omega * t)
    return Desired(
        CENTER + radius * np.array([c, s]),
        radius * omega * np.array([-s, c]),
        -radius * omega**2 * np.array([c, s]),
    )


def hand_state(
    params: LawParams, t: float, r: float, angle: float, v: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray, Desired]:
    d = circle(t)
    x = d.x + r * np.array([math.cos(angle), math.sin(angle)])
    q = ARM.ik(x)
    return q, np.array(v), d


states = st.tuples(
    st.floats(0.0, 10.0),
    st.floats(0.0, 0.12),
    st.floats(0.0, 2 * math.pi),
    st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
)


@settings(max_examples=300, deadline=None)
@given(
    states,
    st.tuples(st.floats(-60.0, 60.0), st.floats(-60.0, 60.0)),
    st.floats(0.5, 1.5),
    st.floats(0.0, 0.05),
    st.floats(20.0, 200.0),
    st.one_of(st.just(6000.0), st.just(30000.0), st.floats(2000.0, 30000.0)),
    st.one_of(
        st.none(),
        st.builds(
            JointFriction,
            st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 2.0)),
            st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 2.0)),
            st.floats(1e-3, 0.1),
        ),
    ),
)
def test_fast_path_equals_general_path(
    state: tuple[float, float, float, tuple[float, float]],
    force: tuple[float, float],
    theta_scale: float,
    a_h: float,
    force_limit: float,
    k1: float,
    friction: JointFriction | None,
) -> None:
    """Both paths agree, also in the force cap's band (with k1 up to 30 000 most draws put
    the cap and its band inside R-DR) and with the rig's friction fed forward."""
    params = CLINICAL.replace(a_h=a_h, force_limit=force_limit, k1=k1, torque_limit=(20.0, 12.0))
    q, qd, d = hand_state(params, *state)
    f_h = np.array(force)
    theta = ARM.theta() * theta_scale
    result = control_step(params, ARM, q, qd, f_h, d, LawState(theta), 1e-3, friction=friction)
    inp = np.concatenate([q, qd, f_h, d.x, d.xd, d.xdd])
    theta_fast = theta.copy()
    out = np.zeros(N_OUT)
    step2(pack(params, ARM.params, friction=friction), inp, theta_fast, 1e-3, out)
    scale = 1.0 + np.max(np.abs(result.tau))
    assert np.allclose(out[0:2], result.tau, rtol=1e-9, atol=1e-10 * scale)
    assert np.allclose(out[OUT_QDDR : OUT_QDDR + 2], result.ref.qdd_r, rtol=1e-9, atol=1e-9)
    assert np.allclose(theta_fast, result.state.theta_hat, rtol=1e-12, atol=1e-12)
    assert int(out[OUT_REGION]) == result.region.code
    assert int(out[OUT_SECTOR]) == result.sector.code


@pytest.mark.parametrize("k1", [6000.0, 30000.0])
@pytest.mark.parametrize("target", ["clock", "paper"])
@settings(max_examples=150)
@given(states)
def test_analytic_qdd_r_equals_central_difference(
    target: str, k1: float, state: tuple[float, float, float, tuple[float, float]]
) -> None:
    """``q̈_r`` is the derivative of ``q̇_r(q, τ)`` along ``(q̇, τ̇ = rate)``."""
    params = CLINICAL.replace(target=target, k1=k1)
    t = state[0]
    q, qd, d = hand_state(params, *state)
    ref = reference(params, ARM, q, qd, d)
    best = math.inf
    # The blends are C², so the central-difference error is O(h² · w'''); small h keeps it
    # well below the tolerance even where the hand crosses TS-SR quickly.
    for h in (1e-6, 1e-7):
        plus = reference(params, ARM, q + h * qd, qd, circle(t + h * ref.rate))
        minus = reference(params, ARM, q - h * qd, qd, circle(t - h * ref.rate))
        numeric = (plus.qd_r - minus.qd_r) / (2 * h)
        best = min(best, float(np.max(np.abs(numeric - ref.qdd_r)) / (1 + np.max(np.abs(numeric)))))
    assert best < 1e-4


@pytest.mark.parametrize("target", ["clock", "paper"])
@given(states)
def test_passivity_identity(
    target: str, state: tuple[float, float, float, tuple[float, float]]
) -> None:
    """``J ℳ s = δẋ + α κ δx`` wherever the guard is idle (errata §3)."""
    params = CLINICAL.replace(target=target)
    q, qd, d = hand_state(params, *state)
    ref = reference(params, ARM, q, qd, d)
    assume(not ref.guard)
    lhs = ref.J @ ref.M_mod @ ref.s
    rhs = ref.delta_xd + params.alpha * ref.kappa * ref.delta_x
    assert np.allclose(lhs, rhs, atol=1e-10)


def test_printed_sign_breaks_the_identity_in_tssr() -> None:
    """With the paper's ``ẋ_f = w ẋ_des + A ẋ_des`` the identity fails inside TS-SR."""
    params = CLINICAL.replace(target="paper")
    rad = radii(params)
    q, qd, d = hand_state(params, 1.0, rad.a_r + 0.3 * params.h_t, 2.0, (0.3, -0.2))
    ref = reference(params, ARM, q, qd, d)
    assert not ref.guard
    wrong_xf = ref.w * d.xd + ref.A @ d.xd
    J_inv = np.linalg.inv(ref.J)
    qd_r_wrong = np.linalg.solve(
        ref.M_mod, J_inv @ (wrong_xf - params.alpha * ref.kappa * ref.delta_x)
    )
    s_wrong = qd - qd_r_wrong
    lhs = ref.J @ ref.M_mod @ s_wrong
    rhs = ref.delta_xd + params.alpha * ref.kappa * ref.delta_x
    assert np.linalg.norm(lhs - rhs) > 1e-3
    assert np.allclose(ref.J @ ref.M_mod @ ref.s, rhs, atol=1e-10)


def test_clock_target_never_needs_the_guard() -> None:
    params = CLINICAL
    rad = radii(params)
    fired = 0
    for angle in np.linspace(0.0, 2 * math.pi, 72, endpoint=False):
        for r in np.linspace(rad.a_r, rad.a_t, 21):
            q, qd, d = hand_state(params, 2.0, float(r), float(angle), (0.1, 0.1))
            ref = reference(params, ARM, q, qd, d)
            fired += ref.guard
            assert np.allclose(ref.M_mod, np.eye(2))
    assert fired == 0


def test_walk_through_tssr_from_every_direction_with_the_paper_target() -> None:
    """The printed target slides to the robot base: ``ℳ`` turns singular inside TS-SR when
    ``Δx`` points towards the base (errata §4). The guard keeps ``det(I − A) ≥ ε``, fires,
    and every torque stays finite."""
    params = LawParams(a_h=0.0, a=30.0, k1=2000.0, target="paper", guard_margin=0.1)
    rad = radii(params)
    fired = 0
    raw_dets = []
    for angle in np.linspace(0.0, 2 * math.pi, 72, endpoint=False):
        direction = np.array([math.cos(angle), math.sin(angle)])
        d = Desired(np.array([0.0, 0.75]), np.zeros(2), np.zeros(2))
        for r in np.linspace(rad.a_r - 0.002, rad.a_t + 0.002, 41):
            x = d.x + r * direction
            if not 0.05 < np.linalg.norm(x) < 1.15:
                continue
            arm = TwoLinkArm(ARM.params.__class__(l1=0.6, l2=0.6))
            q = arm.ik(x)
            qd = np.asarray(np.linalg.solve(arm.jacobian(q), 0.2 * direction), dtype=float)
            ref = reference(params, arm, q, qd, d)
            grad_b = float(ref.grad_w @ d.x)
            raw_dets.append(1.0 - grad_b)
            assert np.linalg.det(np.eye(2) - ref.A) >= params.guard_margin - 1e-12
            result = control_step(params, arm, q, qd, np.zeros(2), d, LawState(arm.theta()), 1e-3)
            assert np.all(np.isfinite(result.tau))
            fired += ref.guard
    assert fired > 0
    assert min(raw_dets) < -10.0 and max(raw_dets) > 10.0


@pytest.mark.parametrize("target", ["clock", "paper"])
@given(
    st.floats(0.0, 2 * math.pi),
    st.floats(1e-6, 0.1),
    st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
    st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0)),
)
def test_safety_stop_region_is_damping_and_compensation_only(
    target: str,
    angle: float,
    extra: float,
    v: tuple[float, float],
    force: tuple[float, float],
) -> None:
    """In SS-SR nothing pulls: the torque is ``−K_s q̇ + Y(q, q̇, 0, 0) θ̂ − Jᵀ f_h`` (the law
    cancels the human force, eq. 14), whatever the weighted target is."""
    params = CLINICAL.replace(target=target, force_limit=300.0, torque_limit=(500.0,))
    rad = radii(params)
    q, qd, d = hand_state(params, 1.0, rad.a_t + extra, angle, v)
    f_h = np.array(force)
    theta = ARM.theta()
    result = control_step(params, ARM, q, qd, f_h, d, LawState(theta), 1e-3)
    assert result.region is Region.SSSR
    assert result.ref.kappa == 0.0
    expected = damping_torque(params, ARM, q, qd, theta) - ARM.jacobian(q).T @ f_h
    assert np.allclose(result.tau, expected, atol=1e-9)
    at_rest = control_step(params, ARM, q, np.zeros(2), np.zeros(2), d, LawState(theta), 1e-3)
    assert np.allclose(at_rest.tau, 0.0, atol=1e-12)


def test_torque_and_force_saturate() -> None:
    params = CLINICAL.replace(torque_limit=(1.0, 0.5), force_limit=10.0)
    q, qd, d = hand_state(params, 1.0, 0.05, 0.3, (1.5, -1.5))
    result = control_step(
        params, ARM, q, qd, np.array([80.0, -80.0]), d, LawState(ARM.theta()), 1e-3
    )
    assert abs(result.tau[0]) <= 1.0 and abs(result.tau[1]) <= 0.5
    assert result.torque_saturated
    assert result.force_saturated


def test_fast_path_refuses_the_paper_target() -> None:
    with pytest.raises(ValueError, match="clock"):
        pack(CLINICAL.replace(target="paper"), ARM.params)


@settings(max_examples=200)
@given(states, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_friction_feed_forward_is_the_model_at_the_reference_velocity(
    state: tuple[float, float, float, tuple[float, float]], viscous: float, coulomb: float
) -> None:
    """The torque with friction minus the torque without is ``F̂(q̇_r)`` before the clip, in
    both paths; a model of zeros changes nothing at all."""
    params = CLINICAL.replace(torque_limit=(60.0, 60.0))
    q, qd, d = hand_state(params, *state)
    friction = JointFriction((viscous, 0.5 * viscous), (coulomb, 0.6 * coulomb), 0.01)
    theta = ARM.theta()
    base = control_step(params, ARM, q, qd, np.zeros(2), d, LawState(theta), 1e-3)
    comp = control_step(
        params, ARM, q, qd, np.zeros(2), d, LawState(theta), 1e-3, friction=friction
    )
    assume(not (base.torque_saturated or comp.torque_saturated))
    np.testing.assert_allclose(comp.tau - base.tau, friction.torque(base.ref.qd_r), atol=1e-12)
    inp = np.concatenate([q, qd, [0.0, 0.0], d.x, d.xd, d.xdd])
    zeros = JointFriction((0.0, 0.0), (0.0, 0.0))
    out_none, out_zero = np.zeros(N_OUT), np.zeros(N_OUT)
    step2(pack(params, ARM.params), inp, theta.copy(), 1e-3, out_none)
    step2(pack(params, ARM.params, friction=zeros), inp, theta.copy(), 1e-3, out_zero)
    np.testing.assert_array_equal(out_none, out_zero)
