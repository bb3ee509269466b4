"""Tests of controller.arm.planar2: kinematics, inertia, Coriolis, gravity, regressor, energy.

Every expected value is worked out by hand, from the textbook formulas written out here, or
by an independent route (finite differences, energy conservation); none is copied from the
implementation's output.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from controller.arm import TwoLinkArm, TwoLinkParams

FloatArray = NDArray[np.float64]

# Unequal links and distinct masses, so that swapping l1/l2 or m1/m2 anywhere shows up.
HAND = TwoLinkParams(l1=0.5, l2=0.3, m1=3.0, m2=2.0, lc1=0.25, lc2=0.15, I1=0.04, I2=0.03)

ANGLE = st.floats(-math.pi, math.pi, allow_nan=False)
RATE = st.floats(-3.0, 3.0, allow_nan=False)


def vec(*values: float) -> FloatArray:
    return np.array(values, dtype=np.float64)


@st.composite
def arm_params(draw: st.DrawFn, gravity: float | None = None) -> TwoLinkParams:
    """Any physically sensible arm; gravity 0 or 9.81 unless fixed by the caller."""
    l1 = draw(st.floats(0.2, 0.6))
    l2 = draw(st.floats(0.2, 0.6))
    return TwoLinkParams(
        l1=l1,
        l2=l2,
        m1=draw(st.floats(0.5, 5.0)),
        m2=draw(st.floats(0.5, 5.0)),
        lc1=l1 * draw(st.floats(0.0, 1.0)),
        lc2=l2 * draw(st.floats(0.0, 1.0)),
        I1=draw(st.floats(0.005, 0.1)),
        I2=draw(st.floats(0.005, 0.1)),
        gravity=draw(st.sampled_from([0.0, 9.81])) if gravity is None else gravity,
    )


@st.composite
def joint_vectors(draw: st.DrawFn, elements: st.SearchStrategy[float]) -> FloatArray:
    return vec(draw(elements), draw(elements))


def mass_by_hand(p: TwoLinkParams, q2: float) -> FloatArray:
    """The textbook inertia matrix written out from masses and lengths."""
    c2 = math.cos(q2)
    m11 = p.I1 + p.m1 * p.lc1**2 + p.I2 + p.m2 * (p.l1**2 + p.lc2**2 + 2.0 * p.l1 * p.lc2 * c2)
    m12 = p.I2 + p.m2 * (p.lc2**2 + p.l1 * p.lc2 * c2)
    m22 = p.I2 + p.m2 * p.lc2**2
    return np.array([[m11, m12], [m12, m22]])


def potential_by_hand(p: TwoLinkParams, q: FloatArray) -> float:
    """Gravitational potential energy (J), gravity along −y: U = g Σ m_i y_ci."""
    y_c1 = p.lc1 * math.sin(q[0])
    y_c2 = p.l1 * math.sin(q[0]) + p.lc2 * math.sin(q[0] + q[1])
    return p.gravity * (p.m1 * y_c1 + p.m2 * y_c2)


def kinetic(arm: TwoLinkArm, q: FloatArray, qd: FloatArray) -> float:
    return 0.5 * float(qd @ arm.mass(q) @ qd)


def mass_dot_fd(arm: TwoLinkArm, q: FloatArray, qd: FloatArray, h: float = 1e-6) -> FloatArray:
    """Ṁ along q̇ by a central difference of mass()."""
    return (arm.mass(q + h * qd) - arm.mass(q - h * qd)) / (2.0 * h)


# --- forward kinematics -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("q", "x"),
    [
        ((0.0, 0.0), (0.8, 0.0)),  # stretched along +x: (l1 + l2, 0)
        ((0.0, math.pi / 2), (0.5, 0.3)),  # elbow at a right angle: (l1, l2)
        ((math.pi / 2, 0.0), (0.0, 0.8)),  # stretched along +y: (0, l1 + l2)
        ((math.pi / 2, math.pi / 2), (-0.3, 0.5)),  # upper arm up, forearm pointing −x
        ((0.0, math.pi), (0.2, 0.0)),  # folded back: (l1 − l2, 0)
        ((math.pi, 0.0), (-0.8, 0.0)),
        ((-math.pi / 2, -math.pi / 2), (-0.3, -0.5)),
    ],
)
def test_fk_hand_worked(q: tuple[float, float], x: tuple[float, float]) -> None:
    arm = TwoLinkArm(HAND)
    np.testing.assert_allclose(arm.fk(vec(*q)), vec(*x), rtol=0.0, atol=1e-12)


def test_fk_default_arm_stretched() -> None:
    arm = TwoLinkArm()
    p = arm.params
    np.testing.assert_allclose(arm.fk(vec(0.0, 0.0)), vec(p.l1 + p.l2, 0.0), atol=1e-12)
    np.testing.assert_allclose(arm.fk(vec(0.0, math.pi / 2)), vec(p.l1, p.l2), atol=1e-12)
    np.testing.assert_allclose(arm.fk(vec(math.pi / 2, 0.0)), vec(0.0, p.l1 + p.l2), atol=1e-12)


def test_reach_is_the_annulus() -> None:
    assert TwoLinkArm(HAND).reach == pytest.approx((0.2, 0.8))


# --- inertia matrix -----------------------------------------------------------------------


# HAND: l1 0.5, l2 0.3, m1 3, m2 2, lc1 0.25, lc2 0.15, I1 0.04, I2 0.03.
# q2 = 0:   M11 = 0.04 + 3·0.0625 + 0.03 + 2·(0.25 + 0.0225 + 2·0.075) = 1.1025
#           M12 = 0.03 + 2·(0.0225 + 0.075) = 0.225,   M22 = 0.03 + 2·0.0225 = 0.075
# q2 = π/2: M11 = 0.2575 + 2·(0.25 + 0.0225) = 0.8025,  M12 = 0.075,  M22 = 0.075
@pytest.mark.parametrize(
    ("q2", "expected"),
    [
        (0.0, ((1.1025, 0.225), (0.225, 0.075))),
        (math.pi / 2, ((0.8025, 0.075), (0.075, 0.075))),
        (math.pi, ((0.5025, -0.075), (-0.075, 0.075))),  # cos q2 = −1
    ],
)
@pytest.mark.parametrize("q1", [0.0, 1.0, -2.5])
def test_mass_hand_worked(q1: float, q2: float, expected: tuple[tuple[float, ...], ...]) -> None:
    arm = TwoLinkArm(HAND)
    np.testing.assert_allclose(arm.mass(vec(q1, q2)), np.array(expected), rtol=0.0, atol=1e-12)


def test_theta_hand_worked() -> None:
    # [I1 + m1 lc1² + I2 + m2 (l1² + lc2²), I2 + m2 lc2², m2 l1 lc2, m1 lc1 + m2 l1, m2 lc2]
    expected = vec(0.8025, 0.075, 0.15, 1.75, 0.3)
    arm = TwoLinkArm(HAND)
    np.testing.assert_allclose(arm.theta(), expected, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(HAND.theta(), expected, rtol=0.0, atol=1e-12)


def test_theta_returns_a_copy() -> None:
    arm = TwoLinkArm(HAND)
    arm.theta()[:] = 0.0
    assert arm.theta()[0] == pytest.approx(0.8025)


@given(p=arm_params(), q=joint_vectors(ANGLE))
def test_mass_matches_textbook_formula(p: TwoLinkParams, q: FloatArray) -> None:
    np.testing.assert_allclose(TwoLinkArm(p).mass(q), mass_by_hand(p, q[1]), rtol=1e-12, atol=1e-14)


@given(p=arm_params(), q=joint_vectors(ANGLE))
def test_mass_symmetric_positive_definite(p: TwoLinkParams, q: FloatArray) -> None:
    M = TwoLinkArm(p).mass(q)
    assert M.shape == (2, 2)
    np.testing.assert_array_equal(M, M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0.0)
    np.linalg.cholesky(M)  # raises LinAlgError unless positive definite


# --- inverse kinematics -------------------------------------------------------------------


@st.composite
def reachable_points(draw: st.DrawFn, margin: float = 0.01) -> tuple[TwoLinkParams, FloatArray]:
    p = draw(arm_params(gravity=0.0))
    r_in, r_out = abs(p.l1 - p.l2), p.l1 + p.l2
    r = draw(st.floats(r_in + margin, r_out - margin))
    phi = draw(ANGLE)
    return p, vec(r * math.cos(phi), r * math.sin(phi))


@given(case=reachable_points(), elbow=st.sampled_from([1, -1]))
def test_fk_of_ik_returns_the_point(case: tuple[TwoLinkParams, FloatArray], elbow: int) -> None:
    p, x = case
    arm = TwoLinkArm(p)
    q = arm.ik(x, elbow=elbow)
    np.testing.assert_allclose(arm.fk(q), x, rtol=0.0, atol=1e-10)
    # The chosen elbow: q2 > 0 for +1, q2 < 0 for −1 (away from the boundary q2 is not 0 or π).
    assert math.copysign(1.0, q[1]) == elbow
    assert 0.0 < abs(q[1]) < math.pi


@given(
    p=arm_params(gravity=0.0),
    q1=ANGLE,
    q2=st.floats(0.05, math.pi - 0.05),
    elbow=st.sampled_from([1, -1]),
)
def test_ik_of_fk_recovers_the_angles(p: TwoLinkParams, q1: float, q2: float, elbow: int) -> None:
    arm = TwoLinkArm(p)
    q = vec(q1, elbow * q2)
    q_back = arm.ik(arm.fk(q), elbow=elbow)
    assert q_back[1] == pytest.approx(q[1], abs=1e-7)
    wrapped = (q_back[0] - q[0] + math.pi) % (2.0 * math.pi) - math.pi  # equal modulo 2π
    assert wrapped == pytest.approx(0.0, abs=1e-7)


def test_ik_hand_worked() -> None:
    arm = TwoLinkArm(HAND)
    # (l1, l2) = (0.5, 0.3) is reached with q = (0, π/2) (elbow up) and, mirrored about
    # the line to the point, by q2 = −π/2 with q1 = 2·atan2(0.3, 0.5).
    np.testing.assert_allclose(arm.ik(vec(0.5, 0.3), elbow=1), vec(0.0, math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(
        arm.ik(vec(0.5, 0.3), elbow=-1), vec(2.0 * math.atan2(0.3, 0.5), -math.pi / 2), atol=1e-12
    )


@pytest.mark.parametrize(
    "x",
    [
        (0.81, 0.0),  # just beyond l1 + l2 = 0.8
        (0.0, -1.5),
        (0.6, 0.6),  # r ≈ 0.849
        (0.19, 0.0),  # just inside the hole |l1 − l2| = 0.2
        (0.0, 0.0),
        (-0.05, 0.1),
    ],
)
@pytest.mark.parametrize("elbow", [1, -1])
def test_ik_out_of_reach_raises(x: tuple[float, float], elbow: int) -> None:
    arm = TwoLinkArm(HAND)
    with pytest.raises(ValueError, match=r"(?i)out of .*reach") as info:
        arm.ik(vec(*x), elbow=elbow)
    # The message names the offending point.
    assert f"{x[0]}" in str(info.value)
    assert f"{x[1]}" in str(info.value)


@given(p=arm_params(gravity=0.0), phi=ANGLE, excess=st.floats(1e-3, 1.0))
def test_ik_beyond_outer_radius_raises(p: TwoLinkParams, phi: float, excess: float) -> None:
    r = p.l1 + p.l2 + excess
    with pytest.raises(ValueError, match="reach"):
        TwoLinkArm(p).ik(vec(r * math.cos(phi), r * math.sin(phi)))


def test_ik_accepts_every_fully_stretched_point() -> None:
    arm = TwoLinkArm()
    for q1 in np.linspace(-3.0, 3.0, 601):
        x = arm.fk(vec(float(q1), 0.0))
        np.testing.assert_allclose(arm.fk(arm.ik(x)), x, atol=1e-7)


# --- Jacobian and its derivative ----------------------------------------------------------


@given(p=arm_params(gravity=0.0), q=joint_vectors(ANGLE))
def test_jacobian_is_the_derivative_of_fk(p: TwoLinkParams, q: FloatArray) -> None:
    arm = TwoLinkArm(p)
    h = 1e-6
    fd = np.empty((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd[:, j] = (arm.fk(q + e) - arm.fk(q - e)) / (2.0 * h)
    np.testing.assert_allclose(arm.jacobian(q), fd, rtol=0.0, atol=1e-8)


def test_jacobian_hand_worked() -> None:
    # At q = (0, π/2) the elbow sits at (l1, 0) and the forearm points along +y:
    # ∂x/∂q1 = (−l2, l1), ∂x/∂q2 = (−l2, 0).
    J = TwoLinkArm(HAND).jacobian(vec(0.0, math.pi / 2))
    np.testing.assert_allclose(J, np.array([[-0.3, -0.3], [0.5, 0.0]]), atol=1e-12)


@given(p=arm_params(gravity=0.0), q=joint_vectors(ANGLE), qd=joint_vectors(RATE))
def test_jacobian_dot_is_the_derivative_along_qd(
    p: TwoLinkParams, q: FloatArray, qd: FloatArray
) -> None:
    arm = TwoLinkArm(p)
    h = 1e-6
    fd = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2.0 * h)
    np.testing.assert_allclose(arm.jacobian_dot(q, qd), fd, rtol=0.0, atol=1e-7)


# --- regressor, Coriolis, gravity ---------------------------------------------------------


@settings(max_examples=200)
@given(
    p=arm_params(),
    q=joint_vectors(ANGLE),
    qd=joint_vectors(RATE),
    v=joint_vectors(RATE),
    a=joint_vectors(st.floats(-10.0, 10.0)),
)
def test_regressor_reproduces_the_dynamics(
    p: TwoLinkParams, q: FloatArray, qd: FloatArray, v: FloatArray, a: FloatArray
) -> None:
    arm = TwoLinkArm(p)
    Y = arm.regressor(q, qd, v, a)
    assert Y.shape == (2, arm.n_params)
    expected = arm.mass(q) @ a + arm.coriolis(q, qd) @ v + arm.gravity(q)
    np.testing.assert_allclose(Y @ arm.theta(), expected, rtol=1e-10, atol=1e-10)


@given(
    p=arm_params(gravity=9.81),
    q=joint_vectors(ANGLE),
    qd=joint_vectors(RATE),
    v=joint_vectors(RATE),
    a=joint_vectors(st.floats(-10.0, 10.0)),
)
def test_regressor_with_gravity_matches_hand_dynamics(
    p: TwoLinkParams, q: FloatArray, qd: FloatArray, v: FloatArray, a: FloatArray
) -> None:
    """Y θ against the textbook M, the gravity torque from the potential, and C from M."""
    arm = TwoLinkArm(p)
    h = 1e-6
    grad_u = np.array(
        [
            (potential_by_hand(p, q + h * e) - potential_by_hand(p, q - h * e)) / (2.0 * h)
            for e in np.eye(2)
        ]
    )
    expected = mass_by_hand(p, q[1]) @ a + arm.coriolis(q, qd) @ v + grad_u
    np.testing.assert_allclose(arm.regressor(q, qd, v, a) @ arm.theta(), expected, atol=1e-7)


def test_regressor_explicit_gravity_params() -> None:
    p = TwoLinkParams(gravity=9.81)
    arm = TwoLinkArm(p)
    q, z = vec(0.3, -0.7), np.zeros(2)
    # With q̇ = v = a = 0 only gravity is left.
    np.testing.assert_allclose(arm.regressor(q, z, z, z) @ arm.theta(), arm.gravity(q), atol=1e-12)
    assert np.linalg.norm(arm.gravity(q)) > 1.0


@given(p=arm_params(), q=joint_vectors(ANGLE))
def test_gravity_is_the_gradient_of_the_potential(p: TwoLinkParams, q: FloatArray) -> None:
    arm = TwoLinkArm(p)
    h = 1e-6
    fd = np.array(
        [
            (potential_by_hand(p, q + h * e) - potential_by_hand(p, q - h * e)) / (2.0 * h)
            for e in np.eye(2)
        ]
    )
    np.testing.assert_allclose(arm.gravity(q), fd, rtol=0.0, atol=1e-7)


def test_gravity_hand_worked() -> None:
    p = TwoLinkParams(
        l1=0.5, l2=0.3, m1=3.0, m2=2.0, lc1=0.25, lc2=0.15, I1=0.04, I2=0.03, gravity=9.81
    )
    # Stretched horizontally: τ1 = g (m1 lc1 + m2 l1 + m2 lc2) = 9.81·2.05, τ2 = g m2 lc2.
    np.testing.assert_allclose(
        TwoLinkArm(p).gravity(vec(0.0, 0.0)), vec(9.81 * 2.05, 9.81 * 0.3), atol=1e-12
    )
    # Pointing straight up: no gravity torque.
    np.testing.assert_allclose(TwoLinkArm(p).gravity(vec(math.pi / 2, 0.0)), 0.0, atol=1e-12)
    # Horizontal rig.
    np.testing.assert_array_equal(TwoLinkArm(HAND).gravity(vec(0.0, 0.0)), 0.0)


@given(p=arm_params(), q=joint_vectors(ANGLE), qd=joint_vectors(RATE))
def test_coriolis_vector_matches_lagrange(p: TwoLinkParams, q: FloatArray, qd: FloatArray) -> None:
    """C(q, q̇) q̇ = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q, both sides built from mass() alone."""
    arm = TwoLinkArm(p)
    h = 1e-6
    grad_t = np.array(
        [(kinetic(arm, q + h * e, qd) - kinetic(arm, q - h * e, qd)) / (2.0 * h) for e in np.eye(2)]
    )
    expected = mass_dot_fd(arm, q, qd) @ qd - grad_t
    np.testing.assert_allclose(arm.coriolis(q, qd) @ qd, expected, rtol=0.0, atol=1e-7)


@given(p=arm_params(), q=joint_vectors(ANGLE), qd=joint_vectors(RATE), x=joint_vectors(RATE))
def test_mdot_minus_2c_is_skew_symmetric(
    p: TwoLinkParams, q: FloatArray, qd: FloatArray, x: FloatArray
) -> None:
    arm = TwoLinkArm(p)
    N = mass_dot_fd(arm, q, qd) - 2.0 * arm.coriolis(q, qd)
    np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7)
    assert float(x @ N @ x) == pytest.approx(0.0, abs=1e-7)


def test_coriolis_vanishes_at_rest_and_when_straight() -> None:
    arm = TwoLinkArm(HAND)
    np.testing.assert_array_equal(arm.coriolis(vec(0.4, 1.2), np.zeros(2)), 0.0)
    np.testing.assert_allclose(arm.coriolis(vec(0.4, 0.0), vec(1.0, -2.0)), 0.0, atol=1e-15)


# --- forward dynamics and energy ----------------------------------------------------------


def _rk4(arm: TwoLinkArm, q: FloatArray, qd: FloatArray, dt: float, steps: int) -> FloatArray:
    tau = np.zeros(2)
    y = np.concatenate([q, qd])

    def f(s: FloatArray) -> FloatArray:
        return np.concatenate([s[2:], arm.forward_dynamics(s[:2], s[2:], tau)])

    for _ in range(steps):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


@pytest.mark.parametrize("params", [TwoLinkParams(), HAND], ids=["default", "hand"])
@pytest.mark.parametrize(
    ("q0", "qd0"),
    [((0.3, 1.2), (1.5, -2.0)), ((-1.0, 0.1), (0.0, 3.0)), ((2.0, -2.5), (-2.0, 0.5))],
)
def test_free_motion_conserves_kinetic_energy(
    params: TwoLinkParams, q0: tuple[float, float], qd0: tuple[float, float]
) -> None:
    arm = TwoLinkArm(params)
    q, qd = vec(*q0), vec(*qd0)
    e0 = kinetic(arm, q, qd)
    y = _rk4(arm, q, qd, dt=1e-3, steps=1000)
    e1 = kinetic(arm, y[:2], y[2:])
    assert abs(e1 - e0) <= 1e-6 * e0
    # The motion is not trivial: the elbow angle actually changed, so C q̇ mattered.
    assert abs(y[1] - q[1]) > 0.1


def test_free_motion_with_gravity_conserves_total_energy() -> None:
    p = TwoLinkParams(gravity=9.81)
    arm = TwoLinkArm(p)
    q, qd = vec(0.2, 0.5), vec(0.5, -1.0)
    e0 = kinetic(arm, q, qd) + potential_by_hand(p, q)
    y = _rk4(arm, q, qd, dt=1e-3, steps=1000)
    e1 = kinetic(arm, y[:2], y[2:]) + potential_by_hand(p, y[:2])
    assert abs(e1 - e0) <= 1e-6 * max(abs(e0), 1.0)


def test_forward_dynamics_inverts_the_equation_of_motion() -> None:
    p = TwoLinkParams(gravity=9.81)
    arm = TwoLinkArm(p)
    q, qd, tau = vec(0.7, -1.1), vec(0.4, 1.3), vec(2.0, -0.5)
    qdd = arm.forward_dynamics(q, qd, tau)
    np.testing.assert_allclose(
        mass_by_hand(p, q[1]) @ qdd + arm.coriolis(q, qd) @ qd + arm.gravity(q), tau, atol=1e-12
    )


# --- parameter validation -----------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "extra"),
    [
        ("m1", -1.0, {}),
        ("m2", -0.5, {}),
        ("m1", 0.0, {}),
        ("l1", -0.4, {}),
        ("I2", -0.01, {}),
        ("lc1", 0.5, {"l1": 0.4}),  # lc1 > l1
        ("lc2", 0.45, {"l2": 0.4}),
        ("lc1", -0.1, {}),
        ("m1", math.nan, {}),
        ("l2", math.nan, {}),
        ("lc1", math.nan, {}),
        ("I1", math.nan, {}),
        ("gravity", math.nan, {}),
        ("m2", math.inf, {}),
        ("gravity", -9.81, {}),
    ],
)
def test_params_reject_bad_values(field: str, value: float, extra: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=rf"\b{field}\b") as info:
        TwoLinkParams(**{field: value, **extra})
    assert repr(value) in str(info.value)


@pytest.mark.parametrize(
    "kwargs",
    [{"lc1": 0.0}, {"lc1": 0.4, "l1": 0.4}, {"lc2": 0.4}, {"gravity": 9.81}, {"gravity": 0.0}],
)
def test_params_accept_edge_values(kwargs: dict[str, float]) -> None:
    TwoLinkParams(**kwargs)


def test_scaled_multiplies_masses_and_inertias_only() -> None:
    s = HAND.scaled(2.0)
    assert (s.l1, s.l2, s.lc1, s.lc2) == (HAND.l1, HAND.l2, HAND.lc1, HAND.lc2)
    assert (s.m1, s.m2, s.I1, s.I2) == pytest.approx((6.0, 4.0, 0.08, 0.06))
    # Every θ entry is linear in the masses and inertias.
    np.testing.assert_allclose(s.theta(), 2.0 * HAND.theta(), rtol=1e-12)
