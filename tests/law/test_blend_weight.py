"""The C² quintic blend and the weight w(r) by hand-worked values (cases the mutation run
of the law found unchecked: the blend's values and derivatives, the weight's gradient and
its array path, the bound on z = r²)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.law import LawParams, ParameterError, radii
from controller.law.smoothstep import falling_blend, smoothstep
from controller.law.weight import gate_z, weight, weight_gradient, weight_z


def test_smoothstep_by_hand() -> None:
    """S(u) = 6u⁵ − 15u⁴ + 10u³, S' = 30u²(1 − u)², S'' = 60u(1 − u)(1 − 2u)."""
    assert smoothstep(0.5) == (0.5, 1.875, 0.0)
    s, ds, dds = smoothstep(0.25)
    assert s == pytest.approx(0.103515625, abs=1e-15)  # 0.25³·(10 − 3.375)
    assert ds == pytest.approx(1.0546875, abs=1e-15)  # 30 · 0.0625 · 0.5625
    assert dds == pytest.approx(5.625, abs=1e-15)  # 60 · 0.25 · 0.75 · 0.5
    assert smoothstep(0.75) == pytest.approx((1.0 - 0.103515625, 1.0546875, -5.625), abs=1e-15)
    assert smoothstep(0.0) == smoothstep(-3.0) == (0.0, 0.0, 0.0)
    assert smoothstep(1.0) == smoothstep(1.5) == smoothstep(7.0) == (1.0, 0.0, 0.0)


def test_smoothstep_refuses_a_non_finite_u_by_its_name() -> None:
    with pytest.raises(ParameterError, match=r"^u = nan"):
        smoothstep(math.nan)


@given(st.floats(0.0, 1.0))
def test_smoothstep_derivatives_are_its_slopes(u: float) -> None:
    """S' and S'' match central differences of S and S' (C²: no jump anywhere in [0, 1])."""
    h = 1e-6
    s_lo, ds_lo, _ = smoothstep(u - h)
    s_hi, ds_hi, _ = smoothstep(u + h)
    _, ds, dds = smoothstep(u)
    assert (s_hi - s_lo) / (2 * h) == pytest.approx(ds, abs=1e-6)
    assert (ds_hi - ds_lo) / (2 * h) == pytest.approx(dds, abs=1e-4)


def test_falling_blend_by_hand() -> None:
    """1 − S((z − z0)/(z1 − z0)) at a quarter of the way, its derivatives scaled by the span."""
    w, dw, ddw = falling_blend(0.3, 0.2, 0.6)  # u = 0.25, span 0.4
    assert w == pytest.approx(1.0 - 0.103515625, abs=1e-12)
    assert dw == pytest.approx(-1.0546875 / 0.4, abs=1e-12)
    assert ddw == pytest.approx(-5.625 / 0.16, abs=1e-12)
    for name, args in (("z", (math.inf, 0.2, 0.6)), ("z0", (0.3, math.nan, 0.6)),
                       ("z1", (0.3, 0.2, -math.inf))):  # fmt: skip
        with pytest.raises(ParameterError, match=rf"^{name} = "):
            falling_blend(*args)


PARAMS = LawParams(a_h=0.02)


def test_the_weight_falls_from_one_at_a_r_to_zero_at_a_t() -> None:
    c = radii(PARAMS)
    mid = math.sqrt(0.5 * (c.a_r**2 + c.a_t**2))  # z half way between a_r² and a_t²
    assert weight(c.a_r, PARAMS) == 1.0 and weight(c.a_t, PARAMS) == 0.0
    assert weight(mid, PARAMS) == pytest.approx(0.5, abs=1e-12)
    assert isinstance(weight(mid, PARAMS), float)


def test_the_weight_of_an_array_is_the_weight_of_each_radius() -> None:
    c = radii(PARAMS)
    r = np.array([[0.0, c.a_r], [0.5 * (c.a_r + c.a_t), 1.0]])
    got = weight(r, PARAMS)
    assert isinstance(got, np.ndarray) and got.shape == (2, 2) and got.dtype == np.float64
    assert got.tolist() == [[weight(float(x), PARAMS) for x in row] for row in r]


def test_the_weights_gradient_is_its_slope_along_the_offset() -> None:
    """∇w = 2 w_z Δx: at Δx half way through the fall, the finite difference of w along Δx."""
    c = radii(PARAMS)
    r = 0.5 * (c.a_r + c.a_t)
    direction = np.array([0.6, 0.8])
    grad = weight_gradient(r * direction, PARAMS)
    h = 1e-7
    slope = (weight(r + h, PARAMS) - weight(r - h, PARAMS)) / (2 * h)  # dw/dr
    assert grad == pytest.approx(slope * direction, rel=1e-6)
    assert grad @ direction < 0.0  # falls outward


def test_a_huge_finite_square_is_far_beyond_a_t_not_an_error() -> None:
    """z = r² may reach 1e150 (r up to 1e75 m): the weight and the gate are 0 there."""
    assert weight_z(1e100, PARAMS) == (0.0, 0.0, 0.0)
    assert gate_z(1e100, PARAMS) == (0.0, 0.0)
    with pytest.raises(ParameterError):
        weight_z(1e151, PARAMS)


def test_the_weight_and_the_gate_name_z_when_it_is_not_finite() -> None:
    for f in (weight_z, gate_z):
        with pytest.raises(ParameterError, match=r"^z = nan"):
            f(math.nan, PARAMS)
