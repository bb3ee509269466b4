"""Tests of controller.analysis.metrics on synthetic sessions whose answers are known exactly."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from controller.analysis.metrics import (
    REGION_NAMES,
    _jacobian_velocity,
    session_metrics,
    sparc,
)
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams
from controller.law import Region
from controller.protocol.messages import Exercise
from controller.protocol.telemetry import (
    FLAG_ESTOP,
    FLAG_SESSION,
    FLAG_STOPPED,
    SAMPLE_DTYPE,
)

FloatArray = NDArray[np.floating[Any]]
DT = 1e-3  # s, the rig's 1 kHz period
CENTER = np.array([0.0, 0.45])


def make_samples(t: FloatArray, **columns: Any) -> NDArray[np.void]:
    """A SAMPLE_DTYPE array at times ``t`` with the given columns (others zero)."""
    out = np.zeros(t.size, dtype=SAMPLE_DTYPE)
    out["seq"] = np.arange(t.size)
    out["t"] = t
    out["flags"] = FLAG_SESSION
    for name, value in columns.items():
        out[name] = value
    return out


def circle(t: FloatArray, radius: float, period: float) -> tuple[FloatArray, FloatArray]:
    """Position and velocity on a circle about CENTER, counter-clockwise, from angle 0."""
    omega = 2.0 * math.pi / period
    phi = omega * t
    x = CENTER + radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    v = radius * omega * np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    return x, v


def minimum_jerk(t: FloatArray, t0: float, duration: float, amplitude: float) -> FloatArray:
    u = np.clip((t - t0) / duration, 0.0, 1.0)
    out: FloatArray = amplitude * u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
    return out


def assert_json_ready(metrics: dict[str, Any]) -> None:
    json.dumps(metrics, allow_nan=False)  # raises on NaN / inf / numpy types


# --------------------------------------------------------------------------- a circle session

R, PERIOD, LAPS, F = 0.10, 4.0, 2, 5.0
OFFSET = np.array([0.006, -0.008])  # ‖d‖ = 0.01 m


@pytest.fixture(scope="module")
def circle_session() -> tuple[NDArray[np.void], list[dict[str, Any]]]:
    n = round(LAPS * PERIOD / DT) + 1  # 8001 samples, t from 0 to 8 s
    t = np.arange(n) * DT
    x_des, v = circle(t, R, PERIOD)
    tangent = v / np.linalg.norm(v, axis=1, keepdims=True)
    region = np.full(n, 3, dtype=np.uint8)
    region[:2000], region[2000:5000], region[5000:7000] = 0, 1, 2
    samples = make_samples(
        t,
        x=x_des + OFFSET,
        x_des=x_des,
        f_allowed=F * tangent,
        f_h=2.0 * F * tangent,
        tau=(1.5, -0.5),
        qd=(0.2, 0.4),
        region=region,
    )
    events = [
        {"kind": "session_started", "detail": ""},
        {"kind": "safety_stop", "detail": "entered SS-SR"},
        {"kind": "config_applied", "detail": "a_h"},
        {"kind": "reset", "detail": "latched stop cleared"},
        {"kind": "emergency_stop", "detail": ""},
        {"kind": "fault", "detail": "stale sensor data"},
    ]
    return samples, events


def test_circle_session_errors_regions_work_and_events(
    circle_session: tuple[NDArray[np.void], list[dict[str, Any]]],
) -> None:
    samples, events = circle_session
    m = session_metrics(samples, events=events)
    assert_json_ready(m)
    n = 8001
    assert m["samples"] == n
    assert m["duration_s"] == pytest.approx(LAPS * PERIOD, rel=1e-12)
    assert m["gaps"] == 0 and m["gap_s"] == 0.0
    assert m["velocity_source"] == "finite_differences"
    # x = x_des + d: every error is ‖d‖
    assert m["rms_error_m"] == pytest.approx(0.01, rel=1e-5)
    assert m["max_error_m"] == pytest.approx(0.01, rel=1e-5)
    # regions: 2000, 3000, 2000 and 1001 samples of equal weight
    expected = {"H-DR": 2000 / n, "R-DR": 3000 / n, "TS-SR": 2000 / n, "SS-SR": 1001 / n}
    assert m["time_fraction"] == pytest.approx(expected, rel=1e-9)
    # a force F along the velocity does F times the arc length: 2 laps of the hand's circle
    arc = LAPS * 2.0 * math.pi * R
    assert m["work_patient_J"] == pytest.approx(F * arc, rel=1e-5)
    assert m["work_patient_raw_J"] == pytest.approx(2.0 * F * arc, rel=1e-5)
    # τᵀq̇ = 1.5·0.2 − 0.5·0.4 = 0.1 W for 8 s
    assert m["work_robot_J"] == pytest.approx(0.8, rel=1e-6)
    assert m["work_robot_positive_J"] == pytest.approx(0.8, rel=1e-6)
    assert m["work_robot_negative_J"] == 0.0
    # events
    assert m["safety_stops"] == 2
    assert m["faults"] == 1
    assert m["stop_reasons"] == ["entered SS-SR", "emergency_stop", "stale sensor data"]
    # the hand moves exactly like the desired point
    assert m["speed_tracking_rms_m_s"] == pytest.approx(0.0, abs=1e-4)
    assert m["repetitions_completed"] is None


def test_region_names_follow_the_law() -> None:
    assert tuple(r.value for r in Region) == REGION_NAMES
    assert [r.code for r in Region] == [0, 1, 2, 3]


def test_robot_work_positive_and_negative_parts() -> None:
    """q̇₁ = A sin(2πt/T) with constant τ₁: the net work over whole periods is 0 and the
    positive part is τ₁ A T/π per period (∫ max(sin, 0) = T/π)."""
    period, periods, amp, tau1 = 2.0, 3, 0.5, 4.0
    t = np.arange(round(periods * period / DT) + 1) * DT
    qd = np.stack([amp * np.sin(2.0 * math.pi * t / period), np.full(t.size, 7.0)], axis=-1)
    m = session_metrics(make_samples(t, qd=qd, tau=(tau1, 0.0)))
    part = tau1 * amp * periods * period / math.pi
    assert m["work_robot_J"] == pytest.approx(0.0, abs=1e-6)
    assert m["work_robot_positive_J"] == pytest.approx(part, rel=1e-5)
    assert m["work_robot_negative_J"] == pytest.approx(-part, rel=1e-5)


def test_sector_fraction_counts_only_pushing_samples() -> None:
    n = 5000
    t = np.arange(n) * DT
    f_h = np.zeros((n, 2))
    sector = np.zeros(n, dtype=np.uint8)
    f_h[:1000], sector[:1000] = (0.3, 0.3), 2  # ‖f_h‖ = 0.42 N: not pushing
    f_h[1000:2000], sector[1000:2000] = (1.0, 0.0), 0
    f_h[2000:2500], sector[2000:2500] = (0.0, 0.6), 1
    f_h[2500:4000], sector[2500:4000] = (-2.0, -2.0), 2
    sector[4000:] = 1  # no force at all
    m = session_metrics(make_samples(t, f_h=f_h, sector=sector))
    assert m["sector_fraction"] == pytest.approx(
        {"kept": 1000 / 3000, "projected": 500 / 3000, "cancelled": 1500 / 3000}, rel=1e-12
    )
    quiet = session_metrics(make_samples(t, sector=sector))
    assert quiet["sector_fraction"] == {"kept": 0.0, "projected": 0.0, "cancelled": 0.0}


def test_speed_tracking_uses_running_samples_only() -> None:
    """The hand drifts from the desired point at u1 = 0.05 m/s while the session runs and at
    other speeds before it, while stopped and in an emergency stop: RMS = u1 exactly."""
    n = 4000
    t = np.arange(n) * DT
    x_des, _ = circle(t, R, PERIOD)
    a, b, c = 1000, 2000, 3000  # running = [a, b), stopped = [b, c), estop = [c, n)
    slope = np.select(
        [np.arange(n) < a - 1, np.arange(n) < b, np.arange(n) < c], [0.3, 0.05, 0.2], 0.1
    )
    drift = np.concatenate([[0.0], np.cumsum(slope[:-1] * DT)])  # continuous, piecewise linear
    flags = np.full(n, FLAG_SESSION, dtype=np.uint16)
    flags[:a] = 0
    flags[b:c] |= FLAG_STOPPED
    flags[c:] |= FLAG_ESTOP
    x = x_des + np.stack([drift, np.zeros(n)], axis=-1)
    m = session_metrics(make_samples(t, x=x, x_des=x_des, flags=flags))
    assert m["speed_tracking_rms_m_s"] == pytest.approx(0.05, abs=2e-4)
    nothing_runs = session_metrics(make_samples(t, x=x, x_des=x_des, flags=flags & 0xFFBF))
    assert nothing_runs["speed_tracking_rms_m_s"] is None


# --------------------------------------------------------------------------- with the arm


def test_jacobian_velocity_matches_the_arm_model() -> None:
    arm = TwoLinkArm()
    rng = np.random.default_rng(1)
    q = rng.uniform(-math.pi, math.pi, (50, 2))
    qd = rng.uniform(-3.0, 3.0, (50, 2))
    expected = np.array([arm.jacobian(qi) @ qdi for qi, qdi in zip(q, qd, strict=True)])
    np.testing.assert_allclose(_jacobian_velocity(q, qd, arm.params), expected, atol=1e-12)
    short = TwoLinkParams(l1=0.3, l2=0.25)
    expected = np.array(
        [TwoLinkArm(short).jacobian(qi) @ qdi for qi, qdi in zip(q, qd, strict=True)]
    )
    np.testing.assert_allclose(_jacobian_velocity(q, qd, short), expected, atol=1e-12)


def test_with_an_arm_the_hand_velocity_comes_from_the_joints() -> None:
    """x is not moving but q̇ says it is: at q = (0, π/2), q̇ = (1, 0) the Jacobian gives
    ẋ = (−l2, l1) = (−0.4, 0.4) m/s, so −1 N along x does 0.4 W."""
    t = np.arange(1001) * DT
    samples = make_samples(
        t, q=(0.0, math.pi / 2), qd=(1.0, 0.0), x=(0.0, 0.4), x_des=(0.0, 0.4), f_allowed=(-1, 0)
    )
    m = session_metrics(samples, arm=TwoLinkParams())
    assert m["work_patient_J"] == pytest.approx(0.4, rel=1e-6)
    assert m["speed_tracking_rms_m_s"] == pytest.approx(0.4 * math.sqrt(2.0), rel=1e-6)
    without = session_metrics(samples)
    assert without["work_patient_J"] == 0.0
    assert without["speed_tracking_rms_m_s"] == 0.0


def test_work_with_the_arm_jacobian() -> None:
    """The hand on a circle, q from inverse kinematics and q̇ = J⁻¹ẋ: the patient's work
    is F·arc and the robot's τᵀΔq for a constant τ (2.25 laps, so Δq ≠ 0)."""
    laps = 2.25
    arm = TwoLinkArm()
    t = np.arange(round(laps * PERIOD / DT) + 1) * DT
    x, v = circle(t, R, PERIOD)
    q = np.array([arm.ik(xi) for xi in x])
    qd = np.array([np.linalg.solve(arm.jacobian(qi), vi) for qi, vi in zip(q, v, strict=True)])
    tangent = v / np.linalg.norm(v, axis=1, keepdims=True)
    tau = np.array([2.0, -1.0])
    samples = make_samples(t, q=q, qd=qd, x=x, x_des=x, f_allowed=F * tangent, tau=tau)
    m = session_metrics(samples, arm=arm.params)
    assert m["velocity_source"] == "jacobian"
    assert m["work_patient_J"] == pytest.approx(F * laps * 2.0 * math.pi * R, rel=1e-5)
    assert m["work_robot_J"] == pytest.approx(float(tau @ (q[-1] - q[0])), rel=1e-4)
    assert m["speed_tracking_rms_m_s"] == pytest.approx(0.0, abs=1e-4)
    fd = session_metrics(samples)
    assert fd["work_patient_J"] == pytest.approx(m["work_patient_J"], rel=1e-5)


# --------------------------------------------------------------------------- gaps and jitter


def test_gap_in_t_uses_the_actual_intervals() -> None:
    """Straight motion at 0.1 m/s for 1 s with samples 300..399 lost (a 101 ms interval)."""
    n = 1001
    keep = np.r_[0:300, 400:n]
    t = (np.arange(n) * DT)[keep]
    speed = np.array([0.06, 0.08])  # 0.1 m/s
    x = np.array([-0.05, 0.40]) + t[:, None] * speed
    region = np.zeros(keep.size, dtype=np.uint8)
    region[299] = 3  # the sample before the gap
    samples = make_samples(
        t, x=x, x_des=x, f_allowed=(3.0, 4.0), tau=(1.0, 1.0), qd=(0.5, 0.25), region=region
    )
    m = session_metrics(samples)
    assert_json_ready(m)
    assert m["samples"] == 901
    assert m["duration_s"] == pytest.approx(1.0, rel=1e-12)
    assert m["gaps"] == 1
    assert m["gap_s"] == pytest.approx(0.100, rel=1e-9)
    # work: (3, 4)·(0.06, 0.08) = 0.5 W for the whole second, gap included
    assert m["work_patient_J"] == pytest.approx(0.5, rel=1e-5)
    assert m["work_robot_J"] == pytest.approx(0.75, rel=1e-9)
    # the gap is not observed time: the pre-gap sample weighs one period, not 101
    assert m["time_fraction"]["SS-SR"] == pytest.approx(1 / 901, rel=1e-6)
    assert m["time_fraction"]["H-DR"] == pytest.approx(900 / 901, rel=1e-6)
    assert m["speed_tracking_rms_m_s"] == pytest.approx(0.0, abs=1e-4)


def test_jittered_periods_weight_the_time_fractions() -> None:
    """Intervals alternate 0.9 / 1.1 ms; even samples (forward 0.9 ms) are in H-DR."""
    h = np.tile([0.9e-3, 1.1e-3], 500)
    t = np.concatenate([[0.0], np.cumsum(h)])
    region = np.where(np.arange(t.size) % 2 == 0, 0, 1).astype(np.uint8)
    m = session_metrics(make_samples(t, region=region))
    assert m["gaps"] == 0
    # 500 × 0.9 ms + the last sample's nominal 1.0 ms (the median) against 500 × 1.1 ms
    assert m["time_fraction"]["H-DR"] == pytest.approx(451 / 1001, rel=1e-9)
    assert m["time_fraction"]["R-DR"] == pytest.approx(550 / 1001, rel=1e-9)


# --------------------------------------------------------------------------- degenerate inputs


def test_empty_session() -> None:
    m = session_metrics(np.zeros(0, dtype=SAMPLE_DTYPE), exercise=Exercise())
    assert_json_ready(m)
    assert m["samples"] == 0
    assert m["duration_s"] == 0.0
    assert m["time_fraction"] == {"H-DR": 0.0, "R-DR": 0.0, "TS-SR": 0.0, "SS-SR": 0.0}
    assert m["rms_error_m"] is None and m["max_error_m"] is None
    for key in ("work_patient_J", "work_patient_raw_J", "work_robot_J"):
        assert m[key] == 0.0
    assert m["sector_fraction"] == {"kept": 0.0, "projected": 0.0, "cancelled": 0.0}
    assert m["safety_stops"] == 0 and m["faults"] == 0 and m["stop_reasons"] == []
    assert m["speed_tracking_rms_m_s"] is None
    assert m["smoothness_sparc"] is None
    assert m["repetitions_completed"] == 0


def test_single_sample() -> None:
    samples = make_samples(
        np.array([12.5]), x=(0.03, 0.49), x_des=(0.0, 0.45), region=1, tau=(3, 3), qd=(1, 1)
    )
    m = session_metrics(samples, exercise=Exercise(), arm=TwoLinkParams())
    assert_json_ready(m)
    assert m["samples"] == 1
    assert m["duration_s"] == 0.0
    assert m["time_fraction"] == {"H-DR": 0.0, "R-DR": 1.0, "TS-SR": 0.0, "SS-SR": 0.0}
    assert m["rms_error_m"] == pytest.approx(0.05, rel=1e-6)
    assert m["max_error_m"] == pytest.approx(0.05, rel=1e-6)
    assert m["work_robot_J"] == 0.0 and m["work_patient_J"] == 0.0
    assert m["speed_tracking_rms_m_s"] is None
    assert m["smoothness_sparc"] is None
    assert m["repetitions_completed"] == 0


def test_non_finite_samples_are_left_out() -> None:
    n = 200
    t = np.arange(n) * DT
    x = np.array([0.0, 0.45]) + t[:, None] * np.array([0.1, 0.0])
    samples = make_samples(t, x=x, x_des=x - (0.0, 0.02), f_allowed=(1.0, 0.0), qd=(1, 0))
    samples["tau"] = (1.0, 0.0)
    samples["f_h"][50] = (math.nan, 1.0)
    samples["q"][60] = (math.inf, 0.0)
    samples["x"][70] = (math.nan, math.nan)
    samples["tau"][80] = (math.nan, 0.0)
    m = session_metrics(samples, arm=TwoLinkParams())
    assert_json_ready(m)
    assert m["nonfinite_samples"] == 4
    assert m["max_error_m"] == pytest.approx(0.02, rel=1e-5)
    # the two intervals next to sample 80 are lost from the robot's work
    assert m["work_robot_J"] == pytest.approx((n - 1 - 2) * DT, rel=1e-9)


def test_rejects_other_arrays() -> None:
    with pytest.raises(ValueError, match="SAMPLE_DTYPE"):
        session_metrics(np.zeros(3, dtype=[("t", "<f8")]))


# --------------------------------------------------------------------------- smoothness


def test_sparc_of_a_minimum_jerk_reach() -> None:
    """The speed bell of a minimum-jerk reach: −1.40 for any duration and amplitude."""
    fs = 1000.0
    values = []
    for duration, amplitude in ((1.0, 0.2), (0.5, 0.05), (2.0, 0.3)):
        t = np.arange(0.0, duration + 0.5 / fs, 1.0 / fs)
        u = t / duration
        speed = amplitude / duration * 30.0 * u**2 * (1.0 - u) ** 2
        value = sparc(speed, fs)
        assert value is not None
        values.append(value)
    assert values[0] == pytest.approx(-1.40, abs=0.02)
    assert max(values) - min(values) < 0.01
    assert sparc(np.zeros(500), fs) is None
    assert sparc(np.ones(1), fs) is None


def test_session_sparc_smooth_reach_against_jerky_ones() -> None:
    t = np.arange(3000) * DT
    direction = np.array([0.6, 0.8])

    def session(path: FloatArray) -> dict[str, Any]:
        x = np.array([-0.1, 0.35]) + path[:, None] * direction
        return session_metrics(make_samples(t, x=x, x_des=x))

    smooth = session(minimum_jerk(t, 0.5, 1.5, 0.2))["smoothness_sparc"]
    assert smooth == pytest.approx(-1.40, abs=0.03)
    two = session(minimum_jerk(t, 0.5, 0.7, 0.1) + minimum_jerk(t, 1.5, 0.7, 0.1))
    envelope = minimum_jerk(t, 0.5, 1.5, 1.0) * (1.0 - minimum_jerk(t, 0.5, 1.5, 1.0))
    tremor = session(minimum_jerk(t, 0.5, 1.5, 0.2) + 0.008 * envelope * np.sin(2 * np.pi * 6 * t))
    for jerky in (two["smoothness_sparc"], tremor["smoothness_sparc"]):
        assert jerky is not None
        assert jerky < smooth - 0.5
    # fewer than 100 samples, or a hand at rest: no value
    assert session_metrics(make_samples(t[:99]))["smoothness_sparc"] is None
    assert session_metrics(make_samples(t, x=(0.1, 0.4)))["smoothness_sparc"] is None


def test_session_sparc_is_unchanged_by_a_gap() -> None:
    """Losing 50 ms of the rest before the reach changes nothing (the grid is resampled)."""
    t_full = np.arange(3000) * DT
    keep = np.r_[0:100, 150:3000]
    path = minimum_jerk(t_full, 0.5, 1.5, 0.2)
    x = np.array([0.0, 0.4]) + path[:, None] * np.array([1.0, 0.0])
    full = session_metrics(make_samples(t_full, x=x, x_des=x))["smoothness_sparc"]
    gap = session_metrics(make_samples(t_full[keep], x=x[keep], x_des=x[keep]))
    assert gap["gaps"] == 1
    assert gap["smoothness_sparc"] == pytest.approx(full, abs=1e-3)


# --------------------------------------------------------------------------- repetitions


def _path_session(x_des: FloatArray) -> NDArray[np.void]:
    t = np.arange(x_des.shape[0]) * DT
    return make_samples(t, x=x_des, x_des=x_des)


def _phases(laps: float, period: float) -> FloatArray:
    return 2.0 * math.pi * np.arange(round(laps * period / DT) + 1) * DT / period


@pytest.mark.parametrize(("laps", "expected"), [(3.0, 3), (3.5, 3), (2.995, 3), (2.9, 2)])
def test_repetitions_of_a_circle(laps: float, expected: int) -> None:
    phi = _phases(laps, 4.0)
    x_des = CENTER + R * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    exercise = Exercise(kind="circle", center=(0.0, 0.45), size=(R, R), period=4.0)
    m = session_metrics(_path_session(x_des), exercise=exercise)
    assert m["repetitions_completed"] == expected


def test_repetitions_leave_out_the_approach() -> None:
    """An approach of 2R (0.32 laps) from the far side, then 2.75 laps: 2, not 3."""
    approach = CENTER + np.linspace(-R, R, 2001)[:, None] * np.array([1.0, 0.0])
    phi = _phases(2.75, 4.0)
    lap = CENTER + R * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    exercise = {"kind": "circle", "center": (0.0, 0.45), "size": (R, R), "period": 4.0}
    m = session_metrics(_path_session(np.concatenate([approach, lap])), exercise=exercise)
    assert m["repetitions_completed"] == 2


@pytest.mark.parametrize(("laps", "expected"), [(2.0, 2), (1.7, 1), (1.995, 2)])
def test_repetitions_of_a_line(laps: float, expected: int) -> None:
    """Out and back along angle 0.5 rad, half-length 0.12 m: a lap is 0.48 m."""
    half, angle = 0.12, 0.5
    u = np.array([math.cos(angle), math.sin(angle)])
    phi = _phases(laps, 6.0)
    x_des = CENTER + (-half * np.cos(phi))[:, None] * u
    exercise = Exercise(kind="line", center=(0.0, 0.45), size=(half, half), angle=angle, period=6)
    assert session_metrics(_path_session(x_des), exercise=exercise)["repetitions_completed"] == (
        expected
    )
    if laps == 2.0:  # the test's own path is 2 laps of 4 half-lengths
        travelled = float(np.sum(np.linalg.norm(np.diff(x_des, axis=0), axis=1)))
        assert travelled == pytest.approx(8.0 * half, rel=1e-6)


def test_repetitions_of_an_ellipse_and_a_figure_eight() -> None:
    a, b, angle = 0.12, 0.07, 0.3
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    phi = _phases(4.0, 5.0)
    ellipse = CENTER + np.stack([a * np.cos(phi), b * np.sin(phi)], axis=-1) @ rot.T
    exercise = Exercise(kind="ellipse", center=(0.0, 0.45), size=(a, b), angle=angle, period=5)
    assert session_metrics(_path_session(ellipse), exercise=exercise)["repetitions_completed"] == 4
    short = _path_session(ellipse[: int(0.9 * ellipse.shape[0])])  # 3.6 laps
    assert session_metrics(short, exercise=exercise)["repetitions_completed"] == 3

    w, h = 0.24, 0.12
    phi = _phases(2.0, 10.0)
    eight = CENTER + np.stack([w / 2 * np.sin(phi), h / 2 * np.sin(2 * phi)], axis=-1)
    exercise = Exercise(kind="figure8", center=(0.0, 0.45), size=(w, h), period=10)
    assert session_metrics(_path_session(eight), exercise=exercise)["repetitions_completed"] == 2
    half = _path_session(eight[: eight.shape[0] * 3 // 4])  # 1.5 laps
    assert session_metrics(half, exercise=exercise)["repetitions_completed"] == 1


def test_repetitions_zero_when_the_path_is_never_reached() -> None:
    x_des = np.tile([0.3, 0.3], (500, 1))
    m = session_metrics(_path_session(x_des), exercise=Exercise())
    assert m["repetitions_completed"] == 0


# --------------------------------------------------------------------------- properties

finite32 = st.floats(-100.0, 100.0, allow_nan=False, width=32)


@st.composite
def random_sessions(draw: st.DrawFn) -> NDArray[np.void]:
    n = draw(st.integers(1, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    h = rng.choice([DT, DT, DT, 0.9 * DT, 1.1 * DT, 0.05, 0.0], size=max(n - 1, 0))
    t = draw(st.floats(0.0, 1e4)) + np.concatenate([[0.0], np.cumsum(h)])
    scale = draw(finite32)
    samples = make_samples(
        t,
        q=rng.uniform(-3, 3, (n, 2)),
        qd=scale * rng.standard_normal((n, 2)),
        x=rng.uniform(-0.5, 0.5, (n, 2)),
        x_des=rng.uniform(-0.5, 0.5, (n, 2)),
        f_h=scale * rng.standard_normal((n, 2)),
        f_allowed=rng.standard_normal((n, 2)),
        tau=scale * rng.standard_normal((n, 2)),
        region=rng.integers(0, 4, n),
        sector=rng.integers(0, 3, n),
        flags=rng.choice([0, FLAG_SESSION, FLAG_SESSION | FLAG_STOPPED], n),
    )
    return samples


@settings(max_examples=60, deadline=None)
@given(random_sessions(), st.booleans())
def test_property_time_fractions_sum_to_one_and_all_finite(
    samples: NDArray[np.void], with_arm: bool
) -> None:
    m = session_metrics(samples, exercise=Exercise(), arm=TwoLinkParams() if with_arm else None)
    assert_json_ready(m)
    fractions = m["time_fraction"]
    assert sum(fractions.values()) == pytest.approx(1.0, rel=1e-9)
    assert all(0.0 <= f <= 1.0 for f in fractions.values())
    assert m["work_robot_positive_J"] >= 0.0 >= m["work_robot_negative_J"]
    assert m["work_robot_positive_J"] + m["work_robot_negative_J"] == pytest.approx(
        m["work_robot_J"], rel=1e-9, abs=1e-9
    )
    pushing = sum(m["sector_fraction"].values())
    assert pushing == 0.0 or pushing == pytest.approx(1.0, rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(random_sessions())
def test_property_no_torque_no_robot_work(samples: NDArray[np.void]) -> None:
    samples["tau"] = 0.0
    m = session_metrics(samples)
    assert m["work_robot_J"] == 0.0
    assert m["work_robot_positive_J"] == 0.0
    assert m["work_robot_negative_J"] == 0.0


def test_one_emergency_stop_is_one_stop_with_its_power_off_report(
    circle_session: tuple[NDArray[np.void], list[dict[str, Any]]],
) -> None:
    """The rig reports an emergency stop, then the motor power removed once the hand is
    braked: one stop (an audit counted 2 per press), both reasons kept."""
    samples, _ = circle_session
    events = [
        {"kind": "emergency_stop", "detail": "emergency stop (category 1)"},
        {"kind": "emergency_stop", "detail": "braked to 0.007 m/s; motor power removed"},
    ]
    m = session_metrics(samples, events=events)
    assert m["safety_stops"] == 1
    assert m["stop_reasons"] == [e["detail"] for e in events]


def test_the_stored_summaries_give_the_same_figures_but_the_robots_work(
    circle_session: tuple[NDArray[np.void], list[dict[str, Any]]],
) -> None:
    """One analytics layer for full-rate samples and the 50 Hz summaries (what-if): the
    summary fields alone give every figure but the robot's work, which is None."""
    samples, events = circle_session
    summary_fields = ("seq", "t", "x", "x_des", "f_h", "f_allowed", "region", "sector", "k_p",
                      "flags")  # fmt: skip
    summaries = np.zeros(samples.size, dtype=[(n, samples.dtype[n]) for n in summary_fields])
    for name in summary_fields:
        summaries[name] = samples[name]
    full = session_metrics(samples, events=events)
    short = session_metrics(summaries, events=events)
    assert full["work_robot_J"] is not None and short["work_robot_J"] is None
    robot = {"work_robot_J", "work_robot_positive_J", "work_robot_negative_J"}
    assert {k: v for k, v in short.items() if k not in robot} == {
        k: v for k, v in full.items() if k not in robot
    }
    with pytest.raises(ValueError, match="q and qd with an arm"):
        session_metrics(summaries, arm=TwoLinkParams())
