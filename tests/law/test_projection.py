"""Parameter projection: ``θ̂`` never leaves the plausible set, the estimated inertia stays
positive definite, projection never moves ``θ̂`` away from any plausible ``θ`` (so it never
raises the Lyapunov function), and the compiled path projects exactly as the general path."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.arm import TwoLinkArm
from controller.arm.planar2 import TwoLinkParams
from controller.law import Desired, LawParams, LawState, control_step
from controller.law import fast2dof as F
from controller.law.projection import ParameterSet, inertia_function, project_cone

ARM = TwoLinkArm()
SET = TwoLinkParams().plausible_set()
LO, HI = np.array(SET.low), np.array(SET.high)
PARAMS = LawParams(a_h=0.02, a=1000.0, k1=6000.0)

# Points anywhere around the set, far outside included.
points = st.lists(st.floats(-3.0, 5.0), min_size=5, max_size=5).map(np.array)
gains = st.lists(st.floats(1e-3, 10.0), min_size=5, max_size=5).map(np.array)


def _plausible(draw_u: np.ndarray) -> np.ndarray:
    """A point of B ∩ {f ≥ ε} from a unit-cube sample (rejection below)."""
    out: np.ndarray = LO + draw_u * (HI - LO)
    return out


def test_the_nominal_and_the_true_arm_are_plausible() -> None:
    true = TwoLinkParams(m1=3.3, m2=2.5, lc1=0.21, lc2=0.27, I1=0.045, I2=0.036)
    assert SET.contains(ARM.theta())
    assert SET.contains(true.theta())
    assert inertia_function(true.theta()) >= SET.inertia_margin  # type: ignore[operator]


@settings(max_examples=400, deadline=None)
@given(points, gains)
def test_projection_lands_in_the_set_with_positive_definite_inertia(
    u: np.ndarray, g: np.ndarray
) -> None:
    prev = ARM.theta()
    out = SET.project(prev, u, g)
    assert SET.contains(out)
    for q2 in np.linspace(0.0, math.pi, 7):
        c2 = math.cos(q2)
        m = np.array(
            [[out[0] + 2 * out[2] * c2, out[1] + out[2] * c2], [out[1] + out[2] * c2, out[1]]]
        )
        assert np.linalg.eigvalsh(m)[0] > 0.0
        assert np.linalg.det(m) >= 0.5 * SET.inertia_margin - 1e-12  # type: ignore[operator]


@settings(max_examples=1000, deadline=None)
@given(points, gains, st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5).map(np.array))
def test_projection_never_moves_away_from_a_plausible_theta(
    u: np.ndarray, g: np.ndarray, cube: np.ndarray
) -> None:
    """Fejér property in the metric L⁻¹: ``‖θ − P(u)‖ ≤ ‖θ − u‖`` for every ``θ ∈ B ∩ K``, so
    the adaptive term ``½ Δθᵀ L⁻¹ Δθ`` of ``V`` is never larger after projection."""
    theta = _plausible(cube)
    assume(inertia_function(theta) >= SET.inertia_margin)  # type: ignore[operator]
    out = SET.project(ARM.theta(), u, g)
    before = float(np.sum((theta - u) ** 2 / g))
    after = float(np.sum((theta - out) ** 2 / g))
    assert after <= before * (1.0 + 1e-9) + 1e-15, (u.tolist(), g.tolist(), theta.tolist())


@settings(max_examples=300, deadline=None)
@given(st.floats(0.01, 2.0), st.floats(0.01, 0.6), st.floats(-0.8, 0.8), gains)
def test_cone_projection_is_the_closest_point(
    u0: float, u1: float, u2: float, g: np.ndarray
) -> None:
    eps = SET.inertia_margin
    assert eps is not None
    x = np.array(project_cone(u0, u1, u2, g, eps))
    u = np.array([u0, u1, u2])
    assert inertia_function(x) >= eps * (1 - 1e-9)
    assert x[1] > 0.0 and x[0] - x[1] > 0.0  # the physical sheet of the cone
    # No point of the cone surface near x is closer (local check around the solution).
    d = 1.0 / g[:3]
    best = float(np.sum(d * (x - u) ** 2))
    rng = np.random.default_rng(0)
    for _ in range(50):
        y = x + rng.normal(scale=1e-3, size=3)
        if inertia_function(y) >= eps:
            assert float(np.sum(d * (y - u) ** 2)) >= best * (1 - 1e-9) - 1e-15


@settings(max_examples=300, deadline=None)
@given(points, gains)
def test_compiled_projection_equals_general_projection(u: np.ndarray, g: np.ndarray) -> None:
    params = PARAMS.replace(L=tuple(float(v) for v in g))
    packed = F.pack(params, ARM.params, SET)
    ok, *fast = F._project(packed, *(float(v) for v in u))
    general = SET.project(ARM.theta(), u, g)
    if ok:
        np.testing.assert_allclose(fast, general, rtol=1e-9, atol=1e-12)
    else:
        np.testing.assert_array_equal(general, ARM.theta())


def _inputs(v: float) -> tuple[np.ndarray, np.ndarray, Desired]:
    q = ARM.ik(np.array([0.12, 0.47]))
    d = Desired(np.array([0.1, 0.45]), np.array([0.0, 0.08]), np.array([-0.06, 0.0]))
    return q, np.array([v, -v]), d


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-3.0, 3.0), st.floats(0.0, 2.0), st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5)
)
def test_both_paths_project_and_dead_zone_alike(
    v: float, deadzone: float, cube: list[float]
) -> None:
    """θ̂ starts anywhere in the box (often on a face); a large gain pushes the update out."""
    pset = TwoLinkParams().plausible_set(deadzone=deadzone)
    params = PARAMS.replace(L=(50.0,))
    theta = _plausible(np.array(cube))
    assume(pset.contains(theta))
    q, qd, d = _inputs(v)
    result = control_step(params, ARM, q, qd, np.zeros(2), d, LawState(theta), 1e-3, pset)
    inp = np.concatenate([q, qd, [0.0, 0.0], d.x, d.xd, d.xdd])
    fast = theta.copy()
    out = np.zeros(F.N_OUT)
    F.step2(F.pack(params, ARM.params, pset), inp, fast, 1e-3, out)
    np.testing.assert_allclose(fast, result.state.theta_hat, rtol=1e-9, atol=1e-12)
    assert pset.contains(fast)
    k_s = np.array(params.gains_for(2)[0])
    if np.linalg.norm(k_s * result.ref.s) <= deadzone:
        assert np.array_equal(fast, theta)


def test_unbounded_set_is_the_plain_update() -> None:
    q, qd, d = _inputs(0.4)
    free = ParameterSet.unbounded(5)
    theta = ARM.theta()
    result = control_step(PARAMS, ARM, q, qd, np.zeros(2), d, LawState(theta), 1e-3, free)
    gains = np.asarray(PARAMS.adaptation_for(5))
    Y = ARM.regressor(q, qd, result.ref.qd_r, result.ref.qdd_r)
    np.testing.assert_allclose(result.state.theta_hat, theta - 1e-3 * gains * (Y.T @ result.ref.s))


@settings(max_examples=20, deadline=None)
@given(st.floats(2e-5, 1e-4), gains)
def test_an_estimate_riding_the_cone_keeps_half_the_margin_with_hysteresis(
    step: float, g: np.ndarray
) -> None:
    """What the law keeps is ``f ≥ ε/2``; a projection lands on ``f ≥ ε``. The band between
    is a hysteresis: an estimate pushed steadily into the cone is projected once per
    crossing of the band, not on every tick (the active-set search costs some 35 times a
    whole compiled step), and both sets contain every plausible arm, so the projection
    still never moves ``θ̂`` away from the true ``θ``."""
    eps = SET.inertia_margin
    assert eps is not None
    theta = SET.project(ARM.theta(), np.array([0.30, 0.15, 0.2, 1.4, 0.5]), g)
    assert inertia_function(theta) >= eps * (1 - 1e-9)  # on the cone, from below it
    push = np.array([-1.0, 1.0, 1.0, 0.0, 0.0]) * step  # lowers f = θ₁(θ₀ − θ₁) − θ₂²
    projections = 0
    for _ in range(1000):
        update = theta + push
        clip = np.clip(update, LO, HI)
        theta = SET.project(theta, update, g)
        assert SET.contains(theta)
        assert inertia_function(theta) >= 0.5 * eps - 1e-15
        if not np.array_equal(theta, clip):
            projections += 1
            assert inertia_function(theta) >= eps * (1 - 1e-9)
    assert 1 <= projections <= 1000 // 10
