"""Stiffness, weight, gate and potential: values, continuity and their derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.law import (
    LawParams,
    applied_stiffness,
    paper_potential,
    potential,
    radii,
    stiffness,
    weight,
    weight_gradient,
)
from controller.law.stiffness import applied_stiffness_z, cap_band_radii, stiffness_z
from controller.law.weight import gate_z, weight_z

params_strategy = st.builds(
    LawParams,
    a_h=st.floats(0.0, 0.3),
    a=st.floats(10.0, 3000.0),
    k1=st.floats(100.0, 20000.0),
    p=st.floats(1e-4, 1e-2),
    h_t=st.floats(0.005, 0.05),
    force_limit=st.floats(20.0, 200.0),
)


def test_stiffness_hand_worked() -> None:
    params = LawParams(a_h=0.0, a=30.0, k1=2000.0)
    r = 0.2
    v = math.exp(-30.0 * r * r)
    assert stiffness(r, params) == pytest.approx(2000.0 * (1 - v) ** 2 * v, rel=1e-14)
    assert stiffness(0.0, params) == 0.0
    assert isinstance(stiffness(0.1, params), float)
    assert np.asarray(stiffness([0.1, 0.2], params)).shape == (2,)


@given(params_strategy, st.floats(0.0, 1.0))
def test_stiffness_is_non_negative_and_zero_in_hdr(params: LawParams, r: float) -> None:
    k = float(stiffness(r, params))
    assert k >= 0.0
    if r <= params.a_h:
        assert k == 0.0
    assert float(applied_stiffness(r, params)) >= 0.0


@given(params_strategy, st.floats(0.0, 0.6))
def test_stiffness_derivative_matches_finite_difference(params: LawParams, r: float) -> None:
    z = r * r
    h = 1e-7
    _, dk = stiffness_z(z, params)
    numeric = (stiffness_z(z + h, params)[0] - stiffness_z(max(z - h, 0.0), params)[0]) / (
        z + h - max(z - h, 0.0)
    )
    # Central-difference error is bounded by h·max|d²k/dz²| ≤ h·2·k1·a².
    assert dk == pytest.approx(numeric, rel=1e-4, abs=2.0 * params.k1 * params.a**2 * h + 1e-9)


@given(params_strategy, st.floats(0.0, 0.6))
def test_applied_stiffness_equals_paper_inside_rdr_below_the_cap(
    params: LawParams, r: float
) -> None:
    c = params._derived
    edges = cap_band_radii(params)
    inside_cap = bool(edges) and edges[0] < r < edges[-1]
    if r <= c.a_r and not inside_cap:
        assert float(applied_stiffness(r, params)) == pytest.approx(float(stiffness(r, params)))
    if r >= c.a_c:
        assert float(applied_stiffness(r, params)) == 0.0


@given(params_strategy, st.floats(1e-4, 0.6))
def test_restoring_force_never_exceeds_the_force_limit(params: LawParams, r: float) -> None:
    assert float(applied_stiffness(r, params)) * r <= params.force_limit * (1 + 1e-12)


@settings(max_examples=60)
@given(params_strategy, st.floats(0.0, 0.6))
def test_potential_gradient_is_the_applied_force(params: LawParams, r: float) -> None:
    h = 1e-6
    numeric = (float(potential(r + h, params)) - float(potential(max(r - h, 0.0), params))) / (
        r + h - max(r - h, 0.0)
    )
    force = float(applied_stiffness(r, params)) * r
    assert numeric == pytest.approx(force, rel=1e-4, abs=1e-4 * params.force_limit)


def test_paper_potential_has_the_closed_form_gradient() -> None:
    params = LawParams(a_h=0.1, a=30.0, k1=2000.0)
    for r in (0.15, 0.3, 0.5):
        h = 1e-6
        numeric = (
            float(paper_potential(r + h, params)) - float(paper_potential(r - h, params))
        ) / (2 * h)
        assert numeric == pytest.approx(float(stiffness(r, params)) * r, rel=1e-6)
    assert float(paper_potential(10.0, params)) == pytest.approx(2000.0 / (6 * 30.0))


@given(params_strategy, st.floats(0.0, 1.0))
def test_weight_bounds(params: LawParams, r: float) -> None:
    rad = radii(params)
    w = float(weight(r, params))
    assert 0.0 <= w <= 1.0
    if r <= rad.a_r:
        assert w == 1.0
    if r >= rad.a_t:
        assert w == 0.0


@given(params_strategy, st.floats(0.0, 1.0))
def test_weight_and_its_derivatives_are_continuous(params: LawParams, r: float) -> None:
    """C²: w, dw/dz and d²w/dz² change by O(h) over a step h, across both blend edges."""
    rad = radii(params)
    span = rad.a_t**2 - rad.a_r**2
    z = r * r
    h = 1e-9 * span
    w0, d0, dd0 = weight_z(z, params)
    w1, d1, dd1 = weight_z(z + h, params)
    assert abs(w1 - w0) <= 2.0 * (15.0 / 8.0) / span * h + 1e-15
    assert abs(d1 - d0) <= 2.0 * (10.0 / math.sqrt(3.0)) / span**2 * h + 1e-12 / span
    assert abs(dd1 - dd0) <= 2.0 * 60.0 / span**3 * h + 1e-9 / span**2


def test_weight_is_c2_at_both_edges() -> None:
    params = LawParams(a_h=0.05)
    rad = radii(params)
    for edge in (rad.a_r, rad.a_t):
        for side in (-1e-12, 1e-12):
            _, d, dd = weight_z(edge**2 + side, params)
            assert abs(d) < 1e-6
            assert abs(dd) < 1e-3


@given(params_strategy, st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))
def test_weight_gradient_matches_finite_difference(params: LawParams, x: float, y: float) -> None:
    dx = np.array([x, y])
    grad = weight_gradient(dx, params)
    h = 1e-7
    numeric = np.array(
        [
            (float(weight(np.hypot(x + h, y), params)) - float(weight(np.hypot(x - h, y), params)))
            / (2 * h),
            (float(weight(np.hypot(x, y + h), params)) - float(weight(np.hypot(x, y - h), params)))
            / (2 * h),
        ]
    )
    scale = 1.0 / (radii(params).a_t - radii(params).a_r)
    assert np.allclose(grad, numeric, atol=1e-4 * scale)


def test_gate_is_one_until_three_quarters_of_tssr_and_zero_in_sssr() -> None:
    params = LawParams(a_h=0.05, h_t=0.02)
    rad = radii(params)
    assert gate_z((rad.a_r + 0.7 * params.h_t) ** 2, params)[0] == 1.0
    assert 0.0 < gate_z((rad.a_r + 0.9 * params.h_t) ** 2, params)[0] < 1.0
    assert gate_z(rad.a_t**2, params)[0] == 0.0
    assert applied_stiffness_z((rad.a_r + 0.5 * params.h_t) ** 2, params) == (0.0, 0.0)
