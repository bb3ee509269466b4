"""The tick's scalar paths (issue 12) against their numpy references: the exercise plan at one
time, the reading checks, the record into the frame, the torque written."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.law.fast2dof import OUT_R, OUT_X, OUT_XD
from controller.paths.trajectories import Circle, Ellipse, FigureEight, Line, Trajectory
from controller.protocol import Exercise
from controller.protocol import telemetry as tm
from controller.runtime.braking import largest_generalized_eigenvalue
from controller.runtime.core import State
from controller.runtime.exercise import ExercisePlan, _minimum_jerk, desired_packed
from controller.runtime.frames import FrameBuilder
from controller.runtime.loop import FixedRateLoop, realtime_setup
from controller.runtime.rig import RigReading
from tests.runtime.test_bumpless import make_core, start


def _reference(plan: ExercisePlan, tau: float) -> np.ndarray:
    """The plan's desired point through the vectorised trajectory sample (numpy)."""
    if tau < plan.approach:
        s, ds, dds = _minimum_jerk(tau / plan.approach)
        d = plan.path_start - plan.start
        return np.concatenate(
            [plan.start + d * s, d * (ds / plan.approach), d * (dds / plan.approach**2)]
        )
    g, gd, gdd = plan._path_clock(tau - plan.approach)
    sample = plan.trajectory.sample(np.array([g]))
    x, v, a = sample.x[0], sample.xd[0], sample.xdd[0]
    return np.concatenate([x, v * gd, a * gd * gd + v * gdd])


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["circle", "ellipse", "line", "figure8"]),
    duration=st.one_of(st.none(), st.floats(2.0, 30.0)),
    hand=st.tuples(st.floats(-0.2, 0.2), st.floats(0.3, 0.6)),
    frac=st.floats(0.0, 1.2),
)
def test_plan_desired_equals_the_vectorised_path(
    kind: str, duration: float | None, hand: tuple[float, float], frac: float
) -> None:
    exercise = Exercise(kind=kind, duration=duration)  # type: ignore[arg-type]
    plan = ExercisePlan(exercise, exercise.path(), np.array(hand))
    end = plan.end if math.isfinite(plan.end) else plan.approach + 20.0
    tau = frac * end
    np.testing.assert_allclose(plan.desired(tau), _reference(plan, tau), rtol=1e-12, atol=1e-12)
    d = plan.at(tau)
    np.testing.assert_array_equal(np.concatenate([d.x, d.xd, d.xdd]), plan.desired(tau))


_COORD = st.floats(-0.3, 0.3)
_SIZE = st.floats(0.01, 0.3)
_TIMING = {"period": st.floats(1.0, 60.0), "ramp": st.sampled_from([0.0, 0.3, 1.0, 2.5])}
_PATHS = st.one_of(
    st.builds(
        Circle,
        center=st.tuples(_COORD, _COORD),
        radius=_SIZE,
        clockwise=st.booleans(),
        **_TIMING,
    ),
    st.builds(
        Ellipse,
        center=st.tuples(_COORD, _COORD),
        semi_axes=st.tuples(_SIZE, _SIZE),
        angle=st.floats(-math.pi, math.pi),
        **_TIMING,
    ),
    st.builds(
        Line,
        start=st.tuples(_COORD, _COORD),
        end=st.tuples(st.floats(0.31, 0.6), _COORD),
        **_TIMING,
    ),
    st.builds(FigureEight, center=st.tuples(_COORD, _COORD), width=_SIZE, height=_SIZE, **_TIMING),
)


@settings(max_examples=400, deadline=None)
@given(
    path=_PATHS,
    length=st.one_of(
        st.none(),
        st.floats(2.0, 40.0).map(lambda d: ("duration", d)),
        st.integers(1, 5).map(lambda n: ("repetitions", n)),
    ),
    hand=st.tuples(st.floats(-0.3, 0.3), st.floats(0.2, 0.7)),
    frac=st.floats(0.0, 1.2),
)
def test_the_compiled_plan_equals_the_python_plan_for_every_path(
    path: Trajectory,
    length: tuple[str, float] | None,
    hand: tuple[float, float],
    frac: float,
) -> None:
    """``desired_packed`` (the loop's compiled path, one formula for all paths through their
    harmonics) against :meth:`ExercisePlan.desired` (plain floats, each path's own
    formulas) at random times of the approach, the path and its slow-down, for random paths
    of every kind."""
    fields: dict[str, Any] = {} if length is None else {length[0]: length[1]}
    exercise = Exercise.model_construct(**fields)  # only duration / repetitions are read
    plan = ExercisePlan(exercise, path, np.array(hand))
    assert plan.packed is not None
    end = plan.end if math.isfinite(plan.end) else plan.approach + 3.0 * path.period
    tau = frac * end
    np.testing.assert_allclose(
        desired_packed(plan.packed, tau), plan.desired(tau), rtol=1e-9, atol=1e-12
    )


def test_a_time_with_no_point_gives_nan_so_the_law_faults() -> None:
    """NaN, or an infinite time on an open-ended path: NaN (the law's step then faults and
    the rig stops), never a made-up point. A finished plan at any later time rests at its
    end point."""
    finite = Exercise(kind="circle", duration=10.0)
    plan = ExercisePlan(finite, finite.path(), np.array([0.05, 0.4]))
    open_ended = ExercisePlan(Exercise(kind="line"), Exercise(kind="line").path(), np.zeros(2))
    assert plan.packed is not None and open_ended.packed is not None
    for packed, tau in ((plan.packed, math.nan), (open_ended.packed, math.nan)):
        assert all(math.isnan(v) for v in desired_packed(packed, tau))
    assert all(math.isnan(v) for v in desired_packed(open_ended.packed, math.inf))
    rest = desired_packed(plan.packed, math.inf)
    np.testing.assert_allclose(rest, plan.desired(plan.end), atol=1e-12)
    assert rest[2:] == (0.0, 0.0, 0.0, 0.0)


_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-1e3, 1e3),
    st.sampled_from([3.5e38, -3.5e38, 1e39, 3.4028234663852886e38, 5e-324]),
)


@settings(max_examples=300, deadline=None)
@given(
    seq=st.integers(0, 2**64 - 1),
    floats=st.lists(_VALUE, min_size=17, max_size=17),
    region=st.integers(0, 3),
    sector=st.integers(0, 2),
    flags=st.integers(0, 2**16 - 1),
)
def test_put_fills_the_same_bytes_as_numpy(
    seq: int, floats: list[float], region: int, sector: int, flags: int
) -> None:
    """One struct pack gives numpy's record, or refuses (a finite value beyond float32) so
    the field-by-field path fills it."""
    t, *f32 = floats
    values = (seq, t, *f32[:14], region, sector, *f32[14:16], flags)
    fast, ref = FrameBuilder("r", 4), FrameBuilder("r", 4)
    slot = ref.slot()
    slot["seq"], slot["t"] = seq, t
    for i, name in enumerate(("q", "qd", "x", "x_des", "f_h", "f_allowed", "tau")):
        with np.errstate(over="ignore"):
            slot[name] = np.array(f32[2 * i : 2 * i + 2])
    slot["region"], slot["sector"] = region, sector
    with np.errstate(over="ignore"):
        slot["k_p"], slot["w"] = f32[14], f32[15]
    slot["flags"] = flags
    with np.errstate(over="ignore"):
        big = any(math.isfinite(v) and not math.isfinite(float(np.float32(v))) for v in f32[:16])
    assert fast.put(values) is not big
    if not big:
        got, want = fast.slot().tobytes(), slot.tobytes()
        a = np.frombuffer(got, dtype=tm.SAMPLE_DTYPE)
        b = np.frombuffer(want, dtype=tm.SAMPLE_DTYPE)
        for name in tm.SAMPLE_DTYPE.names or ():
            np.testing.assert_array_equal(a[name], b[name])  # NaN equals NaN here


def test_huge_readings_are_recorded_through_the_numpy_path() -> None:
    """A reading beyond float32 (finite) is recorded as ±inf, the tick goes on, and the
    sample is there."""
    core, rig = make_core()
    real = rig.read

    def huge() -> RigReading:
        r = real()
        return RigReading(r.stamp, r.q, r.qd, np.array([1e39, -1e39]))

    rig.read = huge  # type: ignore[method-assign]
    with np.errstate(over="ignore"):
        core.tick()
    core._flush()
    sample = core.handoff[-1][0].samples[-1]
    assert sample["f_h"].tolist() == [math.inf, -math.inf]
    assert core.counters.tick_errors == 0


@settings(max_examples=60, deadline=None)
@given(
    where=st.integers(0, 5),
    bad=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_any_non_finite_reading_faults(where: int, bad: float) -> None:
    core, rig = make_core()
    start(core)
    for _ in range(20):
        core.tick()
    real = rig.read

    def spoiled() -> RigReading:
        r = real()
        values = np.concatenate([r.q, r.qd, r.f_h])
        values[where] = bad
        return RigReading(r.stamp, values[0:2], values[2:4], values[4:6])

    rig.read = spoiled  # type: ignore[method-assign]
    core.tick()
    assert core.state is State.STOPPED and core.stop_reason == "non-finite sensor data"
    assert np.all(np.isfinite(np.array(rig.log)))


@pytest.mark.parametrize("bad", [(math.nan, 1.0), (2.0, math.nan), (math.inf, -math.inf)])
def test_a_non_finite_torque_is_written_as_zero_never_as_the_limit(
    bad: tuple[float, float],
) -> None:
    """``min(l, max(−l, nan))`` is ``−l``: the finiteness check must come first."""
    core, rig = make_core()
    core.tick()
    core._write(np.array(bad))
    assert rig.log[-1].tolist() == [0.0, 0.0]
    rig.write(np.array(bad))  # the simulated rig's own guard
    assert np.all(np.isfinite(rig._y))


@pytest.mark.parametrize(
    ("lates", "want"),
    [
        ([40_000] * 256, 60_000),  # 1.5 × 40 µs
        ([0] * 256, 20_000),  # never below the least spin
        ([2_000_000] * 256, 250_000),  # never above the cautious start
        # p99 of 253 × 10 µs and 3 × 100 µs, by hand: the 99th percentile lies 0.45 of
        # the way from the 253rd to the 254th sorted value (0.99 × 255 = 252.45), so
        # 10 + 0.45 × 90 = 50.5 µs; spin 1.5 × 50.5 = 75.75 µs
        ([10_000] * 253 + [100_000] * 3, 75_750),
        ([100_000] * 3 + [10_000] * 253, 75_750),  # the order does not matter
    ],
)
def test_the_spin_follows_the_wake_up_latency_within_its_bounds(
    lates: list[int], want: int
) -> None:
    """The adaptive wait: spin = 1.5 × p99 of the last 256 sleep overshoots, clamped to
    [20 µs, 250 µs] here."""
    core, _ = make_core()
    loop = FixedRateLoop(core, 1000.0, spin_us=250.0, min_spin_us=20.0, manage_gc=False)
    assert loop.spin_ns == 250_000  # starts cautious
    for late in lates[:-1]:
        loop._adapt(late)
    assert loop.spin_ns == 250_000  # learnt only every 256 sleeps
    loop._adapt(lates[-1])
    assert loop.spin_ns == want


def test_realtime_setup_reports_what_it_got() -> None:
    """Refused settings are skipped, never raised; a CPU outside the set is refused."""
    import ctypes
    import os
    import threading

    got: dict[str, object] = {}
    seen: dict[str, object] = {}
    libc = ctypes.CDLL(None, use_errno=True)
    PR_GET_TIMERSLACK = 30

    def probe() -> None:
        before = os.sched_getaffinity(0)
        got.update(realtime_setup(cpu=10_000))
        seen["affinity_kept"] = os.sched_getaffinity(0) == before
        seen["slack_ns"] = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        seen["policy"] = os.sched_getscheduler(0)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert got["cpu"] is None and seen["affinity_kept"]  # refused, and nothing changed
    # what it reports is what the thread has (this machine may refuse either)
    # (a SCHED_FIFO thread has no timer slack at all: the kernel reports 0 for it)
    assert got["timer_slack_1us"] is (0 <= int(str(seen["slack_ns"])) <= 1000)
    assert got["sched_fifo"] is (seen["policy"] == os.SCHED_FIFO)


def test_the_servers_geometry_does_not_import_the_runtime() -> None:
    """The server's metrics and 3D view take the exercise's geometry from the simulator's
    trajectories, never from the rig runtime."""
    import subprocess
    import sys

    code = (
        "import sys, controller.analysis.metrics, server.viewer.geometry as g\n"
        "from controller.protocol import Exercise\n"
        "g.path_points(Exercise())\n"
        "bad = sorted(m for m in sys.modules if m.startswith('controller.runtime'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@settings(max_examples=300, deadline=None)
@given(
    q=st.tuples(st.floats(-math.pi, math.pi), st.floats(0.05, 3.0)),
    xd=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
)
def test_the_stops_braking_bound_equals_numpys_eigenvalue(
    q: tuple[float, float], xd: tuple[float, float]
) -> None:
    """The stop's closed-form largest eigenvalue of ``M⁻¹ JᵀJ`` is numpy's, on the arm's
    reachable joint angles."""
    core, _ = make_core()
    arm = core.arm
    jac = arm.jacobian(np.array(q))
    jj = jac.T @ jac
    expected = float(np.max(np.real(np.linalg.eigvals(np.linalg.solve(arm.mass(np.array(q)), jj)))))
    got = largest_generalized_eigenvalue((jj[0, 0], jj[0, 1], jj[1, 1]), core.brake.mass(q[1]))
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_a_stopped_idle_tick_records_the_hand_from_the_closed_form_kinematics() -> None:
    """After a safety stop, the idle path's recorded hand position and velocity equal the
    arm model's ``fk`` and ``J q̇`` for the reading, and the region is measured from where
    the stop holds the hand."""
    core, _ = make_core()
    start(core)
    for _ in range(300):
        core.tick()
    core._stop(State.STOPPED, "test", "safety_stop")
    core._hold_x = (0.1, 0.45)  # where the stop holds the hand (set by the law's last step)
    for _ in range(5):
        core.tick()
    reading = core._last_reading
    assert reading is not None and core._hold_x is not None
    out = core._out
    x = core.arm.fk(reading.q)
    xd = core.arm.jacobian(reading.q) @ reading.qd
    np.testing.assert_allclose(out[OUT_X : OUT_X + 2], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[OUT_XD : OUT_XD + 2], xd, rtol=0, atol=1e-12)
    assert out[OUT_R] == pytest.approx(float(np.hypot(*(x - np.array(core._hold_x)))), abs=1e-12)


def test_a_session_on_the_compiled_step_follows_the_python_path() -> None:
    """The same session (noisy sensors, an active patient) run twice: once through
    ``session_step`` and once through the Python plan and the law's own step (what a path of
    another form takes). The torques written agree to rounding over approach and path."""
    from controller.sim import patients as pt

    logs = []
    for compiled in (True, False):
        core, rig = make_core(pt.IntentFollowing(), quiet=False, seed=3)
        start(core)
        core.tick()
        assert core.plan is not None and core.plan.packed is not None
        if not compiled:
            core.plan.packed = None
        for _ in range(3000):
            core.tick()
        assert core.state is State.RUNNING
        logs.append(np.array(rig.log))
    np.testing.assert_allclose(logs[0], logs[1], rtol=1e-6, atol=1e-9)
    assert np.max(np.abs(logs[0])) > 0.1  # the law did work: not two idle runs
