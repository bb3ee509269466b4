"""Tests of controller.sim.patients: force formula, each model's signature, composition."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from controller.paths.trajectories import Circle, Line, TrajectorySample
from controller.sim.patients import (
    FADE_SPEED,
    PATIENT_MODELS,
    Composite,
    Conflicting,
    Fatigue,
    IntentFollowing,
    Passive,
    PatientDrive,
    PatientError,
    PatientModel,
    Push,
    Spasticity,
    Spike,
    Tremor,
    hill_factor,
    make_patient,
)

FloatArray = NDArray[np.float64]

DT = 1e-3


def _grid(duration: float, dt: float = DT) -> FloatArray:
    return np.arange(round(duration / dt), dtype=np.float64) * dt


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _norm(a: FloatArray) -> FloatArray:
    return np.hypot(a[..., 0], a[..., 1])


T = _grid(12.0)
CIRCLE = Circle().sample(T)


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# --------------------------------------------------------------------------- PatientDrive


def test_force_formula_worked_case() -> None:
    n = 3
    drive = PatientDrive(
        x_int=np.tile([0.1, 0.2], (n, 1)),
        xd_int=np.tile([0.1, 0.0], (n, 1)),
        k_int=np.full(n, 100.0),
        d_int=np.full(n, 10.0),
        f_ext=np.tile([1.0, 2.0], (n, 1)),
        spastic_gain=20.0,
        spastic_threshold=0.1,
    )
    # spring 100·(0.05, −0.05) = (5, −5); damper 10·(−0.2, −0.4) = (−2, −4); external (1, 2);
    # ‖ẋ‖ = 0.5 → spastic −20·(0.5 − 0.1)·(0.6, 0.8) = (−4.8, −6.4)
    f = drive.force(1, np.array([0.05, 0.25]), np.array([0.3, 0.4]))
    np.testing.assert_allclose(f, [-0.8, -13.4], rtol=1e-12)
    # below the threshold only spring + damper + external: 5 + 10·0.1 + 1, −5 − 0.5 + 2
    f = drive.force(2, np.array([0.05, 0.25]), np.array([0.0, 0.05]))
    np.testing.assert_allclose(f, [7.0, -3.5], rtol=1e-12)
    # zero velocity: no spastic term and no NaN even with a zero threshold
    zero_th = PatientDrive(
        drive.x_int, drive.xd_int, drive.k_int, drive.d_int, drive.f_ext, 20.0, 0.0
    )
    f = zero_th.force(0, np.array([0.1, 0.2]), np.zeros(2))
    np.testing.assert_allclose(f, [1.0 + 10 * 0.1, 2.0], rtol=1e-12)


def test_zero_drive() -> None:
    drive = PatientDrive.zero(5)
    assert len(drive) == 5
    assert drive.x_int.shape == (5, 2)
    assert drive.k_int.shape == (5,)
    np.testing.assert_array_equal(drive.force(4, np.array([0.3, 0.1]), np.array([1.0, -2.0])), 0)
    with pytest.raises(IndexError):
        drive.force(5, np.zeros(2), np.zeros(2))


def test_drive_rejects_inconsistent_arrays() -> None:
    good = PatientDrive.zero(4)
    with pytest.raises(PatientError, match="x_int"):
        PatientDrive(np.zeros((3, 2)), good.xd_int, good.k_int, good.d_int, good.f_ext)
    with pytest.raises(PatientError, match="f_ext"):
        PatientDrive(good.x_int, good.xd_int, good.k_int, good.d_int, np.zeros((4, 3)))
    with pytest.raises(PatientError, match="k_int"):
        PatientDrive(good.x_int, good.xd_int, -np.ones(4), good.d_int, good.f_ext)
    with pytest.raises(PatientError, match="spastic_gain"):
        PatientDrive(good.x_int, good.xd_int, good.k_int, good.d_int, good.f_ext, -1.0)


def test_drive_rejects_bad_inputs() -> None:
    with pytest.raises(PatientError, match="match"):
        Passive().drive(T[:-1], CIRCLE, _rng())
    with pytest.raises(PatientError, match="increasing"):
        Passive().drive(T[::-1].copy(), CIRCLE, _rng())


# --------------------------------------------------------------------------- models


@settings(max_examples=30, deadline=None)
@given(
    k=st.integers(0, T.size - 1),
    x=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    xd=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
)
def test_passive_is_zero(k: int, x: tuple[float, float], xd: tuple[float, float]) -> None:
    drive = Passive().drive(T, CIRCLE, _rng())
    assert np.all(drive.k_int == 0.0)
    assert np.all(drive.d_int == 0.0)
    assert np.all(drive.f_ext == 0.0)
    assert drive.spastic_gain == 0.0
    np.testing.assert_array_equal(drive.force(k, np.array(x), np.array(xd)), 0.0)


def test_intent_follows_the_delayed_path() -> None:
    lag, strength, damping = 0.3, 150.0, 5.0
    drive = IntentFollowing(strength=strength, damping=damping, lag=lag).drive(T, CIRCLE, _rng())
    np.testing.assert_array_equal(drive.k_int, strength)
    np.testing.assert_array_equal(drive.d_int, damping)
    # independent re-sampling of the trajectory at t − lag
    i = np.flatnonzero(T - lag >= 0.0)
    late = Circle().sample(T[i] - lag)
    np.testing.assert_allclose(drive.x_int[i], late.x, atol=1e-7)
    np.testing.assert_allclose(drive.xd_int[i], late.xd, atol=1e-6)
    # before t = lag the idea is held at the start, at rest
    j = np.flatnonzero(T - lag < 0.0)
    np.testing.assert_array_equal(drive.x_int[j], np.broadcast_to(CIRCLE.x[0], (j.size, 2)))
    np.testing.assert_array_equal(drive.xd_int[j], 0.0)
    # a hand on the current desired point is pulled toward the lagged one
    k = int(np.argmin(np.abs(T - 5.0)))
    expected = strength * (late.x[k - i[0]] - CIRCLE.x[k]) + damping * (
        late.xd[k - i[0]] - CIRCLE.xd[k]
    )
    np.testing.assert_allclose(drive.force(k, CIRCLE.x[k], CIRCLE.xd[k]), expected, atol=1e-4)


def test_intent_is_at_rest_while_held_without_ramp() -> None:
    desired = Circle(ramp=0.0).sample(T)  # moving from t = 0 on
    assert _norm(desired.xd[:1])[0] > 0.0
    drive = IntentFollowing(lag=0.5).drive(T, desired, _rng())
    held = T - 0.5 < 0.0
    np.testing.assert_array_equal(drive.xd_int[held], 0.0)
    np.testing.assert_array_equal(drive.x_int[held], np.broadcast_to(desired.x[0], (held.sum(), 2)))
    np.testing.assert_allclose(drive.xd_int[~held], Circle(ramp=0.0).sample(T[~held] - 0.5).xd)


def test_intent_scale_and_offset() -> None:
    scale, offset = 1.5, (0.01, -0.02)
    drive = IntentFollowing(lag=0.0, scale=scale, offset=offset).drive(T, CIRCLE, _rng())
    # distances scale, the remainder is a constant shift: (1 − scale)·mean + offset
    i, j = np.arange(0, T.size - 700, 37), np.arange(700, T.size, 37)
    np.testing.assert_allclose(
        _norm(drive.x_int[i] - drive.x_int[j]), scale * _norm(CIRCLE.x[i] - CIRCLE.x[j])
    )
    shift = drive.x_int - scale * CIRCLE.x
    expected = (1.0 - scale) * CIRCLE.x.mean(axis=0) + np.asarray(offset)
    np.testing.assert_allclose(shift, np.broadcast_to(expected, shift.shape), atol=1e-12)
    np.testing.assert_allclose(drive.xd_int, scale * CIRCLE.xd)


@pytest.mark.parametrize("frequency", [5.0, 7.3])
def test_tremor_frequency_by_fft(frequency: float) -> None:
    t = _grid(10.0)
    desired = Circle().sample(t)
    axis = (0.6, 0.8)
    f = Tremor(amplitude=2.0, frequency=frequency, axis=axis).drive(t, desired, _rng(3)).f_ext
    np.testing.assert_allclose(_cross(f, np.broadcast_to(axis, f.shape)), 0.0, atol=1e-12)
    along = f @ np.asarray(axis)
    spectrum = np.abs(np.fft.rfft(along))
    freqs = np.fft.rfftfreq(t.size, DT)
    assert freqs[int(np.argmax(spectrum))] == pytest.approx(frequency, abs=0.1)
    assert np.abs(along).max() == pytest.approx(2.0, rel=1e-3)
    if frequency == 5.0:  # whole number of cycles: the peak bin holds the full amplitude
        assert 2.0 * spectrum.max() / t.size == pytest.approx(2.0, rel=1e-6)


def test_tremor_random_axis_and_phase() -> None:
    a = Tremor().drive(T, CIRCLE, _rng(1)).f_ext
    b = Tremor().drive(T, CIRCLE, _rng(1)).f_ext
    c = Tremor().drive(T, CIRCLE, _rng(2)).f_ext
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    ref = a[int(np.argmax(_norm(a)))]
    np.testing.assert_allclose(_cross(a, np.broadcast_to(ref, a.shape)), 0.0, atol=1e-12)
    assert _norm(a).max() == pytest.approx(2.0, rel=1e-3)


def test_spasticity_sets_scalars_only() -> None:
    drive = Spasticity(gain=12.0, threshold=0.04).drive(T, CIRCLE, _rng())
    assert drive.spastic_gain == 12.0
    assert drive.spastic_threshold == 0.04
    assert np.all(drive.f_ext == 0.0)
    assert np.all(drive.k_int == 0.0)
    # 0.1 m/s along x: −12·(0.1 − 0.04) along x
    f = drive.force(10, np.array([0.0, 0.4]), np.array([0.1, 0.0]))
    np.testing.assert_allclose(f, [-0.72, 0.0], rtol=1e-12)


@pytest.mark.parametrize("direction", ["perpendicular", "parallel", "against"])
def test_spike_peak_impulse_and_direction(direction: str) -> None:
    time, duration, magnitude = 3.0, 0.15, 60.0
    spike = Spike(time=time, duration=duration, magnitude=magnitude, direction=direction)  # type: ignore[arg-type]
    f = spike.drive(T, CIRCLE, _rng()).f_ext
    size = _norm(f)
    assert size.max() == pytest.approx(magnitude, rel=1e-4)
    assert T[int(np.argmax(size))] == pytest.approx(time + duration / 2, abs=DT)
    assert np.trapezoid(size, T) == pytest.approx(2.0 * magnitude * duration / math.pi, rel=1e-3)
    outside = (time - 1e-9 > T) | (time + duration + 1e-9 < T)
    assert np.all(f[outside] == 0.0)
    v = Circle().sample(np.array([time])).xd[0]  # desired velocity at the spike's start
    on = size > 0.0
    dots = f[on] @ v / (size[on] * math.hypot(*v))
    crosses = _cross(np.broadcast_to(v, f[on].shape), f[on]) / (size[on] * math.hypot(*v))
    if direction == "perpendicular":
        np.testing.assert_allclose(dots, 0.0, atol=1e-9)
        np.testing.assert_allclose(crosses, 1.0)  # left of the motion
    else:
        np.testing.assert_allclose(dots, 1.0 if direction == "parallel" else -1.0)


def test_spike_with_fixed_direction_and_at_rest() -> None:
    f = Spike(time=0.0, direction=(0.0, -1.0)).drive(T, CIRCLE, _rng()).f_ext
    assert np.all(f[:, 0] == 0.0)
    assert f[:, 1].min() == pytest.approx(-60.0, rel=1e-4)
    # at t = 0 the desired velocity is zero: the direction of the motion that follows is used
    f = Spike(time=0.0, direction="parallel").drive(T, CIRCLE, _rng()).f_ext
    assert np.all(np.isfinite(f))
    later = Circle().sample(np.array([0.05])).xd[0]
    assert np.all(f[1:150] @ later > 0.0)
    still = TrajectorySample(
        x=np.tile([0.0, 0.45], (T.size, 1)), xd=np.zeros((T.size, 2)), xdd=np.zeros((T.size, 2))
    )
    with pytest.raises(PatientError, match="direction"):
        Spike(direction="parallel").drive(T, still, _rng())
    assert np.all(np.isfinite(Spike(direction=(1.0, 0.0)).drive(T, still, _rng()).f_ext))


def test_fatigue_decays_to_floor() -> None:
    strength, damping, tau, floor = 150.0, 5.0, 1.0, 0.2
    drive = Fatigue(strength=strength, damping=damping, tau=tau, floor=floor).drive(
        T, CIRCLE, _rng()
    )
    assert drive.k_int[0] == pytest.approx(strength)
    assert drive.d_int[0] == pytest.approx(damping)
    assert np.all(np.diff(drive.k_int) < 0.0)
    k_tau = drive.k_int[int(np.argmin(np.abs(T - tau)))]
    assert k_tau == pytest.approx(strength * (floor + (1 - floor) / math.e), rel=1e-3)
    assert drive.k_int[-1] == pytest.approx(strength * floor, rel=1e-3)  # e^(−12) left
    assert drive.d_int[-1] == pytest.approx(damping * floor, rel=1e-3)
    assert drive.k_int.min() >= strength * floor
    ref = IntentFollowing(lag=0.3).drive(T, CIRCLE, _rng())
    np.testing.assert_allclose(drive.x_int, ref.x_int)


def test_conflicting_against_opposes_motion() -> None:
    f = Conflicting(mode="against", magnitude=8.0).drive(T, CIRCLE, _rng()).f_ext
    v = CIRCLE.xd
    moving = _norm(v) > 0.0
    assert np.all(np.einsum("ij,ij->i", f[moving], v[moving]) < 0.0)
    full = _norm(v) >= FADE_SPEED
    np.testing.assert_allclose(_norm(f[full]), 8.0)
    np.testing.assert_array_equal(f[0], 0.0)


def test_conflicting_across_is_perpendicular() -> None:
    f = Conflicting(mode="across", magnitude=8.0).drive(T, CIRCLE, _rng()).f_ext
    v = CIRCLE.xd
    full = _norm(v) >= FADE_SPEED
    np.testing.assert_allclose(np.einsum("ij,ij->i", f, v), 0.0, atol=1e-12)
    np.testing.assert_allclose(_norm(f[full]), 8.0)
    # fixed side: left of a counter-clockwise circle, i.e. toward its centre
    to_centre = np.asarray(Circle().center) - CIRCLE.x
    assert np.all(np.einsum("ij,ij->i", f[full], to_centre[full]) > 0.0)


@pytest.mark.parametrize("direction", ["parallel", "perpendicular"])
def test_push_fades_in_and_points_right(direction: str) -> None:
    start, magnitude = 2.0, 5.0
    push = Push(direction=direction, magnitude=magnitude, start=start)  # type: ignore[arg-type]
    f = push.drive(T, CIRCLE, _rng()).f_ext
    v = CIRCLE.xd
    assert np.all(f[start > T] == 0.0)
    # halfway through the 0.5 s fade-in S(1/2) = 6/32 − 15/16 + 10/8 = 1/2
    k = int(np.argmin(np.abs(T - (start + 0.25))))
    assert _norm(f[k]) == pytest.approx(magnitude / 2, rel=1e-9)
    after = (start + 0.5 <= T) & (_norm(v) >= FADE_SPEED)
    np.testing.assert_allclose(_norm(f[after]), magnitude)
    unit = f[after] / magnitude
    tangent = v[after] / _norm(v[after])[:, None]
    if direction == "parallel":
        np.testing.assert_allclose(np.einsum("ij,ij->i", unit, tangent), 1.0)
    else:
        np.testing.assert_allclose(_cross(tangent, unit), 1.0)


def test_push_on_a_line_turns_with_the_motion() -> None:
    t = _grid(8.0)
    line = Line().sample(t)
    f = Push(magnitude=5.0).drive(t, line, _rng()).f_ext
    assert np.all(np.isfinite(f))
    v = line.xd
    moving = _norm(v) > 0.0
    assert np.all(np.einsum("ij,ij->i", f[moving], v[moving]) >= 0.0)
    assert np.any(f[:, 0] > 4.9)
    assert np.any(f[:, 0] < -4.9)


DESIRED_CASES = {
    "circle": CIRCLE,
    "line": Line().sample(T),
    "circle-no-ramp": Circle(ramp=0.0).sample(T),
}
ALL_MODELS: list[PatientModel] = [
    *(cls() for cls in PATIENT_MODELS.values()),
    Spike(time=0.0, direction="against"),
    Spike(time=4.0, direction="parallel"),  # turning point of the default line
    Composite((Fatigue(), Tremor(), Spasticity(), Conflicting(mode="against"), Push())),
]


@pytest.mark.parametrize("desired_name", sorted(DESIRED_CASES))
@pytest.mark.parametrize("model", ALL_MODELS, ids=repr)
def test_no_nan_anywhere(model: PatientModel, desired_name: str) -> None:
    desired = DESIRED_CASES[desired_name]
    drive = model.drive(T, desired, _rng())
    for arr in (drive.x_int, drive.xd_int, drive.k_int, drive.d_int, drive.f_ext):
        assert np.all(np.isfinite(arr))
    for k in (0, 1, T.size // 3, T.size - 1):
        assert np.all(np.isfinite(drive.force(k, desired.x[k], np.zeros(2))))
        assert np.all(np.isfinite(drive.force(k, desired.x[k], desired.xd[k])))


# --------------------------------------------------------------------------- Composite

T_SHORT = _grid(4.0, 2e-3)
CIRCLE_SHORT = Circle().sample(T_SHORT)


def _num(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


_PARTS = st.one_of(
    st.just(Passive()),
    st.builds(
        IntentFollowing,
        strength=_num(0, 300),
        damping=_num(0, 20),
        lag=_num(0, 1),
        offset=st.tuples(_num(-0.05, 0.05), _num(-0.05, 0.05)),
        scale=_num(0.5, 1.5),
    ),
    st.builds(
        Fatigue,
        strength=_num(0, 300),
        damping=_num(0, 20),
        lag=_num(0, 1),
        tau=_num(0.5, 30),
        floor=_num(0, 1),
    ),
    st.builds(Tremor, amplitude=_num(0, 5), frequency=_num(1, 12)),
    st.builds(Conflicting, mode=st.sampled_from(["across", "against"]), magnitude=_num(0, 10)),
    st.builds(
        Push,
        direction=st.sampled_from(["parallel", "perpendicular"]),
        magnitude=_num(0, 10),
        start=_num(0, 3),
    ),
    st.builds(
        Spike,
        time=_num(0, 3.5),
        duration=_num(0.05, 0.3),
        magnitude=_num(0, 80),
        direction=st.sampled_from(["perpendicular", "parallel", "against"]),
    ),
)


@settings(max_examples=60, deadline=None)
@given(
    parts=st.lists(_PARTS, min_size=1, max_size=4),
    spastic=st.one_of(st.none(), st.builds(Spasticity, gain=_num(0, 40), threshold=_num(0, 0.1))),
    seed=st.integers(0, 2**32 - 1),
    k=st.integers(0, T_SHORT.size - 1),
    x=st.tuples(_num(-0.5, 0.5), _num(0.0, 0.8)),
    xd=st.tuples(_num(-0.5, 0.5), _num(-0.5, 0.5)),
)
def test_composite_force_is_sum_of_parts(
    parts: list[PatientModel],
    spastic: Spasticity | None,
    seed: int,
    k: int,
    x: tuple[float, float],
    xd: tuple[float, float],
) -> None:
    models = [*parts, *([] if spastic is None else [spastic])]
    composite = Composite(tuple(models)).drive(T_SHORT, CIRCLE_SHORT, _rng(seed))
    rng = _rng(seed)  # the composite drives its parts in order from one generator
    drives = [m.drive(T_SHORT, CIRCLE_SHORT, rng) for m in models]
    xa, xda = np.array(x), np.array(xd)
    # Springs, dampers and external forces add, then the sum is Hill-scaled as one force;
    # the spastic resistance adds outside the scaling.
    off = [replace(d, hill_speed=math.inf) for d in drives]
    active = np.sum(
        [
            d.force(k, xa, xda)
            for d, m in zip(off, models, strict=True)
            if not isinstance(m, Spasticity)
        ]
        or [np.zeros(2)],
        axis=0,
    )
    resist = np.sum(
        [d.force(k, xa, xda) for d, m in zip(off, models, strict=True) if isinstance(m, Spasticity)]
        or [np.zeros(2)],
        axis=0,
    )
    norm = float(np.hypot(*active))
    along = float(xda @ active) / norm if norm > 0.0 else 0.0
    expected = hill_factor(along, composite.hill_speed) * active + resist
    np.testing.assert_allclose(composite.force(k, xa, xda), expected, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(composite.k_int, np.sum([d.k_int for d in drives], axis=0))


def test_composite_without_springs_and_empty() -> None:
    drive = Composite((Tremor(axis=(1.0, 0.0)), Push())).drive(T, CIRCLE, _rng())
    assert np.all(drive.k_int == 0.0)
    assert np.all(np.isfinite(drive.x_int))
    assert np.all(np.isfinite(drive.xd_int))
    empty = Composite().drive(T, CIRCLE, _rng())
    np.testing.assert_array_equal(empty.force(7, np.array([0.1, 0.4]), np.array([0.2, 0.0])), 0)


def test_composite_spastic_threshold_is_minimum_of_spastic_parts() -> None:
    parts = (Spasticity(gain=10.0, threshold=0.1), Passive(), Spasticity(gain=5.0, threshold=0.03))
    drive = Composite(parts).drive(T, CIRCLE, _rng())
    assert drive.spastic_gain == pytest.approx(15.0)
    assert drive.spastic_threshold == pytest.approx(0.03)
    # summed resistance at 0.2 m/s: 10·0.1 + 5·0.17 = 1.85 N <= 15·0.17 = 2.55 N (composite)
    f = drive.force(0, CIRCLE.x[0], np.array([0.0, 0.2]))
    np.testing.assert_allclose(f, [0.0, -2.55], atol=1e-12)


def test_composite_springs_by_hand() -> None:
    # two springs 100 N/m toward (0, 0.4) and 300 N/m toward (0.04, 0.4): 400 N/m toward (0.03, 0.4)
    a = IntentFollowing(strength=100.0, damping=0.0, lag=0.0, offset=(0.0, 0.0), scale=0.0)
    b = IntentFollowing(strength=300.0, damping=0.0, lag=0.0, offset=(0.04, 0.0), scale=0.0)
    desired = TrajectorySample(
        x=np.tile([0.0, 0.4], (5, 1)), xd=np.zeros((5, 2)), xdd=np.zeros((5, 2))
    )
    drive = Composite((a, b)).drive(_grid(5 * DT), desired, _rng())
    np.testing.assert_allclose(drive.k_int, 400.0)
    np.testing.assert_allclose(drive.x_int, np.tile([0.03, 0.4], (5, 1)), atol=1e-15)


def test_composite_rejects_non_models() -> None:
    with pytest.raises(PatientError, match="parts"):
        Composite((Passive(), "tremor"))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- parameters

BAD_PARAMS: list[tuple[Callable[[], PatientModel], str]] = [
    (lambda: IntentFollowing(strength=-1.0), "strength"),
    (lambda: IntentFollowing(lag=-0.1), "lag"),
    (lambda: IntentFollowing(scale=-1.0), "scale"),
    (lambda: IntentFollowing(offset=(0.0,)), "offset"),  # type: ignore[arg-type]
    (lambda: Tremor(amplitude=-2.0), "amplitude"),
    (lambda: Tremor(frequency=0.0), "frequency"),
    (lambda: Tremor(axis=(1.0, 1.0)), "axis"),
    (lambda: Spasticity(gain=math.nan), "gain"),
    (lambda: Spasticity(threshold=-0.05), "threshold"),
    (lambda: Fatigue(tau=0.0), "tau"),
    (lambda: Fatigue(floor=1.5), "floor"),
    (lambda: Conflicting(mode="sideways"), "mode"),  # type: ignore[arg-type]
    (lambda: Conflicting(magnitude=-8.0), "magnitude"),
    (lambda: Push(direction="up"), "direction"),  # type: ignore[arg-type]
    (lambda: Push(start=-1.0), "start"),
    (lambda: Spike(duration=0.0), "duration"),
    (lambda: Spike(time=-3.0), "time"),
    (lambda: Spike(direction="sideways"), "direction"),  # type: ignore[arg-type]
    (lambda: Spike(direction=(0.0, 0.5)), "direction"),
]


@pytest.mark.parametrize(("factory", "param"), BAD_PARAMS)
def test_bad_parameters_are_named(factory: Callable[[], PatientModel], param: str) -> None:
    with pytest.raises(PatientError, match=rf"\.{param} = .*allowed") as info:
        factory()
    assert isinstance(info.value, ValueError)


def test_registry() -> None:
    expected = {"passive", "intent", "tremor", "spasticity", "fatigue", "conflicting"}
    assert set(PATIENT_MODELS) == expected | {"push", "spike"}
    for name, cls in PATIENT_MODELS.items():
        assert cls.name == name
        assert isinstance(make_patient(name), cls)
    tremor = make_patient("tremor", frequency=8.0)
    assert isinstance(tremor, Tremor)
    assert tremor.frequency == 8.0


def test_make_patient_errors() -> None:
    with pytest.raises(PatientError, match="zombie") as info:
        make_patient("zombie")
    for name in PATIENT_MODELS:
        assert name in str(info.value)
    with pytest.raises(PatientError, match="amplitude"):
        make_patient("spike", amplitude=3.0)
    with pytest.raises(PatientError, match="floor"):
        make_patient("fatigue", floor=-0.1)
