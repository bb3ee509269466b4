"""The interaction controller of eq. (14): hand-worked sectors, passivity and continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from controller.law import LawParams, Sector, interaction, mu_s, mu_x, radii

P = LawParams(a_h=0.2, beta=math.radians(30.0), w_s=0.01)
vec = st.tuples(st.floats(-100.0, 100.0), st.floats(-100.0, 100.0)).map(np.array)
small_vec = st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)).map(np.array)


def _rot(angle: float) -> np.ndarray:
    return np.array([math.cos(angle), math.sin(angle)])


def test_retained_force_passes_unchanged() -> None:
    f, sector = interaction([3.0, 1.0], [-1.0, 0.0], 0.1, P)
    assert sector is Sector.RR
    assert np.allclose(f, [3.0, 1.0])


def test_projected_force_hand_worked() -> None:
    # −s_x along +x, f_h at γ = 75°: projected onto the +30° edge with cos²(45°) = 1/2.
    f_h = 4.0 * _rot(math.radians(75.0))
    f, sector = interaction(f_h, [-0.5, 0.0], 0.1, P)
    assert sector is Sector.PR
    assert np.allclose(f, 4.0 * 0.5 * _rot(math.radians(30.0)))
    # The mirror case picks the other edge.
    f, _ = interaction(4.0 * _rot(math.radians(-75.0)), [-0.5, 0.0], 0.1, P)
    assert np.allclose(f, 2.0 * _rot(math.radians(-30.0)))


def test_cancelled_force_is_zero() -> None:
    f, sector = interaction(5.0 * _rot(math.radians(130.0)), [-1.0, 0.0], 0.1, P)
    assert sector is Sector.CR
    assert np.allclose(f, 0.0)


def test_restoring_band_scales_by_mu_x_and_safety_stop_cancels() -> None:
    r = radii(P)
    mid = 0.5 * (r.a_h + r.a_r)
    f, _ = interaction([2.0, 0.0], [-1.0, 0.0], mid, P)
    assert np.allclose(f, [2.0 * math.sin(math.pi / 4) ** 2, 0.0])
    f, sector = interaction([2.0, 0.0], [-1.0, 0.0], r.a_r + 1e-6, P)
    assert sector is Sector.CR and np.allclose(f, 0.0)


def test_mu_s_fades_below_w_s() -> None:
    assert mu_s(0.0, 0.01) == 0.0
    assert mu_s(0.005, 0.01) == pytest.approx(0.5)
    assert mu_s(0.02, 0.01) == 1.0
    assert mu_x(0.0, P) == 1.0
    assert mu_x(radii(P).a_r, P) == 0.0


@given(vec, small_vec, st.floats(0.0, 0.6), st.floats(0.0, math.radians(80.0)))
def test_human_can_only_reduce_the_sliding_error(
    f_h: np.ndarray, s_x: np.ndarray, r: float, beta: float
) -> None:
    params = P.replace(beta=beta)
    f, _ = interaction(f_h, s_x, r, params)
    assert float(s_x @ f) <= 1e-9 * (1.0 + np.linalg.norm(f_h))
    assert np.linalg.norm(f) <= np.linalg.norm(f_h) * (1 + 1e-12)


@given(st.floats(0.1, 50.0), st.floats(0.0, math.radians(80.0)), st.floats(0.0, 2 * math.pi))
def test_force_is_continuous_across_sector_edges(mag: float, beta: float, base: float) -> None:
    params = P.replace(beta=beta)
    s_x = -_rot(base) * 0.5
    for edge in (beta, beta + 0.5 * math.pi):
        for sign in (1.0, -1.0):
            eps = 1e-7
            f_in, _ = interaction(mag * _rot(base + sign * (edge - eps)), s_x, 0.1, params)
            f_out, _ = interaction(mag * _rot(base + sign * (edge + eps)), s_x, 0.1, params)
            assert np.linalg.norm(f_in - f_out) <= 1e-5 * mag


@given(vec, small_vec)
def test_force_is_continuous_across_region_edges(f_h: np.ndarray, s_x: np.ndarray) -> None:
    r = radii(P)
    eps = 1e-9
    for edge in (r.a_h, r.a_r):
        f_in, _ = interaction(f_h, s_x, edge - eps, P)
        f_out, _ = interaction(f_h, s_x, edge + eps, P)
        assert np.linalg.norm(f_in - f_out) <= 1e-6 * (1.0 + np.linalg.norm(f_h))


@given(vec, st.floats(0.0, 2 * math.pi))
def test_force_fades_continuously_as_s_x_vanishes(f_h: np.ndarray, angle: float) -> None:
    assume(np.linalg.norm(f_h) > 0)
    f, _ = interaction(f_h, 1e-9 * _rot(angle), 0.1, P)
    assert np.linalg.norm(f) <= 1e-12 * np.linalg.norm(f_h) + 1e-12


def test_zero_inputs_give_zero_force() -> None:
    f, _ = interaction([0.0, 0.0], [1.0, 2.0], 0.1, P)
    assert np.allclose(f, 0.0)
    f, _ = interaction([1.0, 2.0], [0.0, 0.0], 0.1, P)
    assert np.allclose(f, 0.0)


def test_three_dimensional_projection_stays_in_the_plane() -> None:
    f_h = np.array([0.0, 1.0, 1.0])
    s_x = np.array([-1.0, 0.0, 0.0])
    f, sector = interaction(f_h, s_x, 0.1, P)
    assert sector is Sector.PR
    assert f[1] == pytest.approx(f[2])
    assert float(s_x @ f) < 0.0
