"""Region radii (the paper's Section IV figures) and region classification."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.law import LawParams, Region, radii, region_of, restoring_part, stiffness
from controller.law.constants import exact_threshold_root


@pytest.mark.parametrize(("a_h", "a_i", "a_r"), [(0.0, 0.1914, 0.4799), (0.2, 0.2768, 0.5199)])
def test_paper_radii_to_four_digits(a_h: float, a_i: float, a_r: float) -> None:
    r = radii(LawParams(a_h=a_h, a=30.0, p=1e-3, h_t=0.01))
    assert round(r.a_i, 4) == a_i
    assert round(r.a_r, 4) == a_r
    assert r.a_t == pytest.approx(r.a_r + 0.01)
    assert r.a_h == a_h


def test_exact_reading_differs_in_the_fourth_digit() -> None:
    paper = radii(LawParams(a_h=0.0, a_r_reading="paper"))
    exact = radii(LawParams(a_h=0.0, a_r_reading="exact"))
    assert round(paper.a_r, 3) == round(exact.a_r, 3)
    assert round(paper.a_r, 4) != round(exact.a_r, 4)


@given(st.floats(1e-5, 0.1))
def test_exact_root_solves_the_threshold_equation(p: float) -> None:
    v = exact_threshold_root(p)
    assert 0.0 < v < 1.0 / 3.0
    assert v * (1.0 - v) ** 2 == pytest.approx(p, rel=1e-12)


@given(st.floats(0.0, 0.3), st.floats(10.0, 2000.0), st.floats(1e-4, 1e-2))
def test_exact_reading_hits_the_relative_threshold(a_h: float, a: float, p: float) -> None:
    params = LawParams(a_h=a_h, a=a, p=p, a_r_reading="exact")
    r = radii(params)
    assert float(stiffness(r.a_r, params)) / params.k1 == pytest.approx(p, rel=1e-9)


@given(st.floats(0.0, 0.3), st.floats(10.0, 2000.0))
def test_a_i_is_the_peak_of_the_stiffness(a_h: float, a: float) -> None:
    params = LawParams(a_h=a_h, a=a)
    r = radii(params)
    h = 1e-4 * r.a_i
    peak = float(stiffness(r.a_i, params))
    assert peak == pytest.approx(4.0 * params.k1 / 27.0, rel=1e-12)
    assert peak >= float(stiffness(r.a_i - h, params))
    assert peak >= float(stiffness(r.a_i + h, params))
    assert r.a_h <= r.a_i < r.a_r < r.a_t


def test_region_boundaries() -> None:
    params = LawParams(a_h=0.2)
    r = radii(params)
    assert region_of(0.0, params) is Region.HDR
    assert region_of(r.a_h, params) is Region.HDR
    assert region_of(math.nextafter(r.a_h, 1.0), params) is Region.RDR
    assert region_of(r.a_r, params) is Region.RDR
    assert region_of(math.nextafter(r.a_r, 1.0), params) is Region.TSSR
    assert region_of(r.a_t, params) is Region.SSSR
    assert region_of(10.0, params) is Region.SSSR
    assert restoring_part(0.25, params) == "IR-DR"
    assert restoring_part(0.4, params) == "DR-DR"
    assert restoring_part(0.1, params) is None
    assert [reg.value for reg in Region] == ["H-DR", "R-DR", "TS-SR", "SS-SR"]
    assert all(Region.from_code(reg.code) is reg for reg in Region)


def test_robot_dominant_has_no_free_band() -> None:
    params = LawParams(a_h=0.0)
    assert region_of(0.0, params) is Region.HDR
    assert region_of(1e-9, params) is Region.RDR
