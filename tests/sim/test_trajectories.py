"""Tests of controller.paths.trajectories: derivatives, phase ramp, geometry, feasibility."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from controller.paths.trajectories import (
    TRAJECTORIES,
    Circle,
    Ellipse,
    FigureEight,
    Line,
    Trajectory,
    TrajectoryError,
    TrajectorySample,
    make_trajectory,
    validate,
)

FloatArray = NDArray[np.float64]

CASES: list[Trajectory] = [
    Circle(),
    Circle(clockwise=True, ramp=2.5, period=5.0),
    Circle(ramp=0.0),
    Ellipse(),
    Ellipse(center=(0.05, 0.4), semi_axes=(0.05, 0.15), angle=0.7, ramp=0.4),
    Line(),
    Line(start=(0.1, 0.3), end=(-0.05, 0.55), period=4.0, ramp=3.0),
    FigureEight(),
    FigureEight(width=0.2, height=0.2, period=4.0, ramp=0.0),
]
RAMPED = [c for c in CASES if c.ramp > 0.0]


def _ids(cases: list[Trajectory]) -> list[str]:
    return [repr(c) for c in cases]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _grid(traj: Trajectory, h: float) -> FloatArray:
    """Times covering the ramp densely and 1.5 periods after it, all >= 2h."""
    during = np.linspace(2.0 * h, traj.ramp, 101) if traj.ramp > 0.0 else np.empty(0)
    after = traj.ramp + np.linspace(0.0, 1.5 * traj.period, 401)[1:]
    return np.concatenate([during, after])


def _check_finite_differences(traj: Trajectory, t: FloatArray, h: float = 1e-5) -> None:
    s, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    np.testing.assert_allclose(s.xd, (sp.x - sm.x) / (2.0 * h), rtol=0.0, atol=1e-7)
    np.testing.assert_allclose(s.xdd, (sp.xd - sm.xd) / (2.0 * h), rtol=0.0, atol=1e-6)


# --------------------------------------------------------------------------- derivatives


@pytest.mark.parametrize("traj", CASES, ids=_ids(CASES))
def test_derivatives_match_central_differences(traj: Trajectory) -> None:
    _check_finite_differences(traj, _grid(traj, 1e-5))


@st.composite
def _random_trajectory(draw: st.DrawFn) -> Trajectory:
    def num(lo: float, hi: float) -> float:
        return draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False))

    period = num(1.0, 20.0)
    ramp = draw(st.one_of(st.just(0.0), st.floats(0.05, 3.0)))
    center = (num(-0.2, 0.2), num(0.2, 0.6))
    kind = draw(st.sampled_from(sorted(TRAJECTORIES)))
    if kind == "circle":
        return Circle(center, num(0.01, 0.2), period, draw(st.booleans()), ramp)
    if kind == "ellipse":
        return Ellipse(center, (num(0.01, 0.2), num(0.01, 0.2)), num(-4.0, 4.0), period, ramp)
    if kind == "line":
        end = (center[0] + num(0.02, 0.3), center[1] + num(-0.3, 0.3))
        return Line(center, end, period, ramp)
    return FigureEight(center, num(0.02, 0.3), num(0.02, 0.3), period, ramp)


@settings(max_examples=60, deadline=None)
@given(traj=_random_trajectory(), frac=st.floats(0.0, 1.0))
def test_derivatives_match_central_differences_random(traj: Trajectory, frac: float) -> None:
    h = 1e-6  # the jerk grows like 1/ramp³ for short ramps
    t0 = 4 * h + frac * (traj.ramp + 2.0 * traj.period)
    _check_finite_differences(traj, np.array([t0, 0.5 * t0, t0 + traj.period]), h)


@pytest.mark.parametrize("traj", RAMPED, ids=_ids(RAMPED))
def test_starts_at_rest(traj: Trajectory) -> None:
    s = traj.sample(np.array([0.0]))
    assert s.x.shape == (1, 2)
    assert np.all(s.xd == 0.0)
    assert np.all(s.xdd == 0.0)


def test_start_points_by_hand() -> None:
    t0 = np.array([0.0])
    np.testing.assert_allclose(Circle(center=(0.1, 0.4), radius=0.05).sample(t0).x, [[0.15, 0.4]])
    ell = Ellipse(center=(0.0, 0.5), semi_axes=(0.1, 0.04), angle=math.pi / 2)
    np.testing.assert_allclose(ell.sample(t0).x, [[0.0, 0.6]], atol=1e-15)
    np.testing.assert_allclose(Line(start=(-0.1, 0.3), end=(0.1, 0.5)).sample(t0).x, [[-0.1, 0.3]])
    np.testing.assert_allclose(FigureEight(center=(0.02, 0.47)).sample(t0).x, [[0.02, 0.47]])


@pytest.mark.parametrize("traj", RAMPED, ids=_ids(RAMPED))
def test_c2_at_end_of_ramp(traj: Trajectory) -> None:
    eps = 1e-9 * traj.ramp
    left, right = traj.sample(np.array([traj.ramp - eps])), traj.sample(np.array([traj.ramp + eps]))
    for a, b in ((left.x, right.x), (left.xd, right.xd), (left.xdd, right.xdd)):
        np.testing.assert_allclose(a, b, rtol=0.0, atol=1e-7)
    # At t = ramp: φ = ω·ramp·∫₀¹S = ω·ramp/2, φ̇ = ω, φ̈ = 0.
    phi, phid, phidd = traj.phase(np.array([traj.ramp]))
    omega = 2.0 * math.pi / traj.period
    np.testing.assert_allclose([phi[0], phid[0], phidd[0]], [omega * traj.ramp / 2, omega, 0.0])


def test_circle_state_at_end_of_ramp_by_hand() -> None:
    r, period, ramp = 0.1, 8.0, 1.0
    omega = 2.0 * math.pi / period
    phi = omega * ramp / 2.0
    s = Circle(center=(0.0, 0.45), radius=r, period=period, ramp=ramp).sample(np.array([ramp]))
    np.testing.assert_allclose(s.x[0], [r * math.cos(phi), 0.45 + r * math.sin(phi)])
    np.testing.assert_allclose(s.xd[0], [-r * omega * math.sin(phi), r * omega * math.cos(phi)])
    np.testing.assert_allclose(
        s.xdd[0], [-r * omega**2 * math.cos(phi), -r * omega**2 * math.sin(phi)]
    )


@pytest.mark.parametrize("traj", CASES, ids=_ids(CASES))
def test_periodic_after_ramp(traj: Trajectory) -> None:
    t = traj.ramp + np.linspace(0.0, traj.period, 57)
    a, b = traj.sample(t), traj.sample(t + traj.period)
    for u, v in ((a.x, b.x), (a.xd, b.xd), (a.xdd, b.xdd)):
        np.testing.assert_allclose(u, v, rtol=0.0, atol=1e-10)


@pytest.mark.parametrize("traj", CASES, ids=_ids(CASES))
def test_phase_monotone(traj: Trajectory) -> None:
    phi, phid, _ = traj.phase(np.linspace(0.0, traj.ramp + traj.period, 2001))
    assert np.all(np.diff(phi) > 0.0)
    assert np.all(phid >= 0.0)
    assert phid.max() == pytest.approx(2.0 * math.pi / traj.period)


# --------------------------------------------------------------------------- geometry


@pytest.mark.parametrize("clockwise", [False, True])
def test_circle_radius_centre_and_direction(clockwise: bool) -> None:
    c, r, period, ramp = (0.03, 0.42), 0.08, 6.0, 1.0
    circle = Circle(center=c, radius=r, period=period, clockwise=clockwise, ramp=ramp)
    s = circle.sample(np.linspace(0.0, 3 * period, 3001))
    rel = s.x - np.asarray(c)
    np.testing.assert_allclose(np.hypot(rel[:, 0], rel[:, 1]), r, rtol=1e-12)
    turn = _cross(rel, s.xd)[1:]
    assert np.all(turn < 0.0) if clockwise else np.all(turn > 0.0)
    after = circle.sample(ramp + np.linspace(0.0, period, 100))
    np.testing.assert_allclose(np.hypot(*after.xd.T), 2.0 * math.pi * r / period, rtol=1e-12)
    # after the ramp φ = ω(t − ramp/2) = π/2 at t = ramp/2 + period/4
    top = circle.sample(np.array([ramp / 2 + period / 4])).x[0]
    np.testing.assert_allclose(top, [c[0], c[1] - r if clockwise else c[1] + r], atol=1e-12)
    assert circle.max_speed() == pytest.approx(2.0 * math.pi * r / period, rel=1e-12)


def test_ellipse_lies_on_rotated_ellipse() -> None:
    c, (a, b), angle = (0.02, 0.44), (0.12, 0.05), 0.6
    s = Ellipse(center=c, semi_axes=(a, b), angle=angle).sample(np.linspace(0.0, 10.0, 999))
    rel = s.x - np.asarray(c)
    u = math.cos(angle) * rel[:, 0] + math.sin(angle) * rel[:, 1]
    v = -math.sin(angle) * rel[:, 0] + math.cos(angle) * rel[:, 1]
    np.testing.assert_allclose((u / a) ** 2 + (v / b) ** 2, 1.0, rtol=1e-12)


def test_line_reaches_both_ends_and_stays_on_segment() -> None:
    start, end, period, ramp = (-0.1, 0.35), (0.14, 0.5), 6.0, 1.0
    line = Line(start=start, end=end, period=period, ramp=ramp)
    # φ = ω(t − ramp/2): φ = π (end) at ramp/2 + period/2, φ = 2π (start) at ramp/2 + period
    s = line.sample(np.array([ramp / 2 + period / 2, ramp / 2 + period]))
    np.testing.assert_allclose(s.x, [end, start], atol=1e-12)
    np.testing.assert_allclose(s.xd, 0.0, atol=1e-12)
    x = line.sample(np.linspace(0.0, 2 * period, 2001)).x
    seg = np.asarray(end) - np.asarray(start)
    rel = x - np.asarray(start)
    np.testing.assert_allclose(_cross(rel, np.broadcast_to(seg, rel.shape)), 0.0, atol=1e-15)
    lam = rel @ seg / (seg @ seg)
    assert lam.min() >= -1e-12
    assert lam.max() <= 1 + 1e-12
    assert lam.max() == pytest.approx(1.0, abs=1e-5)
    length = math.hypot(*seg)
    assert line.max_speed() == pytest.approx(math.pi * length / period, rel=1e-9)


def test_figure_eight_is_a_gerono_lemniscate() -> None:
    c, w, h, period, ramp = (0.01, 0.46), 0.24, 0.12, 10.0, 1.0
    fig = FigureEight(center=c, width=w, height=h, period=period, ramp=ramp)
    x = fig.sample(ramp + np.linspace(0.0, period, 4001)).x
    X = 2.0 * (x[:, 0] - c[0]) / w
    Y = (x[:, 1] - c[1]) / h
    np.testing.assert_allclose(X**4 - X**2 + Y**2, 0.0, atol=1e-12)
    assert np.abs(x[:, 0] - c[0]).max() == pytest.approx(w / 2, rel=1e-6)
    assert np.abs(x[:, 1] - c[1]).max() == pytest.approx(h / 2, rel=1e-6)
    mid = fig.sample(np.array([ramp / 2 + period / 2])).x[0]  # φ = π: back at the crossing
    np.testing.assert_allclose(mid, c, atol=1e-12)


@pytest.mark.parametrize("traj", CASES, ids=_ids(CASES))
def test_max_speed_matches_finite_differences(traj: Trajectory) -> None:
    t = traj.ramp + np.linspace(0.0, traj.period, 200_001)
    x = traj.sample(t).x
    fd = np.hypot(*np.diff(x, axis=0).T) / (t[1] - t[0])
    assert traj.max_speed() == pytest.approx(float(fd.max()), rel=1e-4)


# --------------------------------------------------------------------------- inputs


def test_sample_shapes_and_scalar() -> None:
    circle = Circle()
    s = circle.sample(np.array([2.0]))
    assert isinstance(s, TrajectorySample)
    assert s.x.shape == s.xd.shape == s.xdd.shape == (1, 2)
    np.testing.assert_array_equal(circle.sample(2.0).x, s.x)
    assert circle.sample(np.linspace(0, 1, 7)).x.shape == (7, 2)


@pytest.mark.parametrize(
    "t", [np.array([-0.1, 1.0]), np.array([[0.0, 1.0]]), np.array([0.0, math.nan])]
)
def test_sample_rejects_bad_times(t: FloatArray) -> None:
    with pytest.raises(TrajectoryError):
        Circle().sample(t)


BAD_PARAMS: list[tuple[Callable[[], Trajectory], str]] = [
    (lambda: Circle(radius=-0.1), "radius"),
    (lambda: Circle(radius=0.0), "radius"),
    (lambda: Circle(period=0.0), "period"),
    (lambda: Circle(ramp=-1.0), "ramp"),
    (lambda: Circle(center=(math.nan, 0.4)), "center"),
    (lambda: Circle(center=(0.1, 0.2, 0.3)), "center"),  # type: ignore[arg-type]
    (lambda: Circle(clockwise="yes"), "clockwise"),  # type: ignore[arg-type]
    (lambda: Ellipse(semi_axes=(0.1, 0.0)), "semi_axes"),
    (lambda: Ellipse(angle=math.inf), "angle"),
    (lambda: Line(start=(0.1, 0.4), end=(0.1, 0.4)), "end"),
    (lambda: Line(period=-6.0), "period"),
    (lambda: FigureEight(width=0.0), "width"),
    (lambda: FigureEight(height=-0.1), "height"),
]


@pytest.mark.parametrize(("factory", "param"), BAD_PARAMS)
def test_bad_parameters_are_named(factory: Callable[[], Trajectory], param: str) -> None:
    with pytest.raises(TrajectoryError, match=rf"\.{param} = .*allowed") as info:
        factory()
    assert isinstance(info.value, ValueError)


# --------------------------------------------------------------------------- validate

ARM = {"l1": 0.3, "l2": 0.3}


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_validate_accepts_default_paths(name: str) -> None:
    validate(make_trajectory(name), **ARM, a_t=0.02)


@pytest.mark.parametrize(
    ("traj", "limit"),
    [
        (Circle(center=(0.0, 0.5), radius=0.15), "0.5800"),  # reaches 0.65 > 0.6 − 0.02
        (Circle(center=(0.0, 0.05), radius=0.04), "0.0200"),  # comes to 0.01 < 0 + 0.02
    ],
)
def test_validate_rejects_leaving_the_workspace(traj: Trajectory, limit: str) -> None:
    with pytest.raises(TrajectoryError, match="leaves the workspace") as info:
        validate(traj, **ARM, a_t=0.0)
    assert limit in str(info.value)
    assert "t = " in str(info.value)


def test_validate_rejects_base_point_inside_a_t_disc() -> None:
    near_base = Circle(center=(0.0, 0.12), radius=0.08)  # closest approach 0.04 m
    validate(near_base, **ARM, a_t=0.01)  # 0.04 >= 0.01 + 0.02
    with pytest.raises(TrajectoryError, match="singularity") as info:
        validate(near_base, **ARM, a_t=0.05)  # 0.04 < 0.05 + 0.02
    msg = str(info.value)
    assert "a_t" in msg
    assert "base" in msg
    assert "0.0400" in msg  # distance to the base point
    assert "0.0700" in msg  # required clearance


def test_validate_rejects_outer_reach_within_a_t() -> None:
    wide = Circle(center=(0.0, 0.45), radius=0.12)  # reaches 0.57 m of 0.6 m
    validate(wide, **ARM, a_t=0.005)  # 0.03 >= 0.005 + 0.02
    with pytest.raises(TrajectoryError, match="singularity") as info:
        validate(wide, **ARM, a_t=0.03)  # 0.03 < 0.03 + 0.02
    msg = str(info.value)
    assert "a_t" in msg
    assert "outer" in msg
    assert "0.0300" in msg


def test_validate_rejects_inner_reach_circle_for_unequal_links() -> None:
    # |l1 − l2| = 0.1 m; the path comes to 0.13 m from the base, 0.03 m from that circle
    path = Circle(center=(0.0, 0.2), radius=0.07)
    validate(path, l1=0.35, l2=0.25, a_t=0.005)
    with pytest.raises(TrajectoryError, match="singularity") as info:
        validate(path, l1=0.35, l2=0.25, a_t=0.03)
    assert "inner" in str(info.value)


@pytest.mark.parametrize(
    ("kwargs", "param"),
    [
        ({"l1": 0.0, "l2": 0.3, "a_t": 0.02}, "l1"),
        ({"l1": 0.3, "l2": -0.3, "a_t": 0.02}, "l2"),
        ({"l1": 0.3, "l2": 0.3, "a_t": -0.02}, "a_t"),
        ({"l1": 0.3, "l2": 0.3, "a_t": 0.02, "margin": math.nan}, "margin"),
    ],
)
def test_validate_rejects_bad_arm(kwargs: dict[str, float], param: str) -> None:
    with pytest.raises(TrajectoryError, match=param):
        validate(Circle(), **kwargs)


# --------------------------------------------------------------------------- registry


def test_registry() -> None:
    assert set(TRAJECTORIES) == {"circle", "ellipse", "line", "figure8"}
    for name, cls in TRAJECTORIES.items():
        assert cls.name == name
        assert isinstance(make_trajectory(name), cls)
    small = make_trajectory("circle", radius=0.05, clockwise=True)
    assert isinstance(small, Circle)
    assert small.radius == 0.05
    assert small.clockwise


def test_make_trajectory_errors() -> None:
    with pytest.raises(TrajectoryError, match="spiral") as info:
        make_trajectory("spiral")
    for name in ("circle", "ellipse", "line", "figure8"):
        assert name in str(info.value)
    with pytest.raises(TrajectoryError, match="radius"):
        make_trajectory("line", radius=0.1)
    with pytest.raises(TrajectoryError, match="width"):
        make_trajectory("figure8", width=-1.0)
