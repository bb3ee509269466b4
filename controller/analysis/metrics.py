"""Figures of merit of one therapy session, computed from its telemetry and events alone.

Pure functions (numpy only, no I/O, no database). :func:`session_metrics` returns a
JSON-ready ``dict`` (Python ``int``/``float``/``str``/``None``/``list``/``dict`` only, never
NaN or infinity). Units are SI and named in every key: m, m/s, N, J, s.

Time base
---------
``t`` (s) is the rig's clock of each sample. Every integral and every derivative uses the
*actual* interval ``h_i = t[i+1] − t[i]`` of each sample (negative or non-finite intervals
count as 0), never a constant period:

* the nominal period ``dt`` is the median of the positive intervals;
* an interval longer than ``GAP_FACTOR · dt`` (1.5 periods, at least one sample lost) is a
  *gap*; ``gaps`` counts them and ``gap_s`` is the time they hide, ``Σ (h_i − dt)``;
* a sample's *weight* (for the time fractions) is its zero-order-hold time: its forward
  interval ``h_i``, but only ``dt`` across a gap (what happened in a gap is unknown, so the
  fractions are of the *observed* time) and ``dt`` for the last sample;
* integrals (work) use the trapezoidal rule over the actual intervals, so a gap is bridged
  by linear interpolation of the power; with finite differences the velocity across a gap
  is the mean velocity over it, which keeps the displacement (and so the work of a force)
  right.

Velocities
----------
The hand velocity ``ẋ`` is ``J(q) q̇`` when ``arm`` is given (the 2-link Jacobian of
``controller/arm/planar2.py``, evaluated for every sample), otherwise finite differences
of ``x`` over ``t``: per interval ``Δx_i / h_i`` for work (so ``∫ fᵀẋ dt`` becomes
``Σ ½(f_i + f_{i+1})ᵀ Δx_i``, exact for piecewise-linear motion) and central differences
``(x[i+1] − x[i−1]) / (t[i+1] − t[i−1])`` (one-sided at the ends) per sample for speeds.
``ẋ_des`` is always the central difference of ``x_des`` over ``t``.

Non-finite values (a sensor fault can put NaN in ``q``, ``q̇`` or ``f_h``) are left out:
such a sample does not enter the errors, and an integral term that involves it counts 0.
``nonfinite_samples`` says how many samples had any non-finite field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.arm.planar2 import TwoLinkParams
from controller.law import REGION_NAMES
from controller.paths.trajectories import build_trajectory
from controller.protocol.messages import Exercise
from controller.protocol.telemetry import FLAG_ESTOP, FLAG_SESSION, FLAG_STOPPED

__all__ = [
    "GAP_FACTOR",
    "LAP_TOLERANCE",
    "PATH_START_TOLERANCE_M",
    "PUSH_THRESHOLD_N",
    "REGION_NAMES",
    "REQUIRED_FIELDS",
    "SECTOR_NAMES",
    "SPARC_AMPLITUDE_THRESHOLD",
    "SPARC_MAX_CUTOFF_HZ",
    "SPARC_MIN_SAMPLES",
    "SPARC_PADLEVEL",
    "session_metrics",
    "sparc",
]

FloatArray = NDArray[np.float64]

#: Sector names by telemetry code (0 RR kept, 1 PR projected, 2 CR cancelled).
SECTOR_NAMES = ("kept", "projected", "cancelled")
#: ‖f_h‖ (N) above which the patient counts as pushing, for ``sector_fraction``.
PUSH_THRESHOLD_N = 0.5
#: An interval longer than this many nominal periods is a gap.
GAP_FACTOR = 1.5
#: SPARC parameters (Balasubramanian et al. 2015): maximum cut-off frequency (Hz),
#: amplitude threshold of the normalised spectrum, zero-padding level, fewest samples.
SPARC_MAX_CUTOFF_HZ = 10.0
SPARC_AMPLITUDE_THRESHOLD = 0.05
SPARC_PADLEVEL = 4
SPARC_MIN_SAMPLES = 100
#: Longer (resampled) speed profiles are block-averaged down to at most this many points
#: before the FFT, which bounds memory for sessions of hours (the band of SPARC is ≤ 10 Hz).
SPARC_MAX_POINTS = 1 << 18
#: A lap counts once at least ``1 − LAP_TOLERANCE`` of its length has been travelled.
LAP_TOLERANCE = 0.01
#: The desired point has reached the start of the path when it is this close to it (m).
PATH_START_TOLERANCE_M = 1e-3
_LAP_POINTS = 1 << 16
_STOP_KINDS = ("safety_stop", "emergency_stop")
_FAULT_KINDS = ("fault",)
_FLOAT_FIELDS = ("t", "q", "qd", "x", "x_des", "f_h", "f_allowed", "tau", "k_p", "w")
#: The fields every figure but the robot's work needs: a stored session's 50 Hz summaries
#: (``server.sessions.store.SUMMARY_DTYPE``) have them; without ``tau`` and ``qd`` the
#: robot's work is ``None``.
REQUIRED_FIELDS = ("t", "x", "x_des", "f_h", "f_allowed", "region", "sector", "flags")


# --------------------------------------------------------------------------- helpers


def _column(samples: NDArray[np.void], name: str) -> FloatArray:
    return np.asarray(samples[name], dtype=np.float64)


def _finite_or_zero(values: FloatArray) -> FloatArray:
    return np.where(np.isfinite(values), values, 0.0)


def _sum(values: FloatArray) -> float:
    """Sum of the finite terms (0 for none)."""
    return float(np.sum(_finite_or_zero(values)))


def _trapezoid(power: FloatArray, h: FloatArray) -> float:
    """``∫ P dt`` by the trapezoidal rule over the actual intervals ``h`` (J for W)."""
    if power.size < 2:
        return 0.0
    return _sum(0.5 * (power[:-1] + power[1:]) * h)


def _central_difference(y: FloatArray, t: FloatArray) -> FloatArray:
    """``dy/dt`` per sample: central differences inside, one-sided at the ends; 0 where
    the time span is not positive (and for a single sample)."""
    n = y.shape[0]
    out: FloatArray = np.zeros_like(y)
    if n < 2:
        return out
    # neighbours: (i − 1, i + 1) inside, (0, 1) and (n − 2, n − 1) at the ends
    dy = np.empty_like(y)
    dy[1:-1] = y[2:] - y[:-2]
    dy[0], dy[-1] = y[1] - y[0], y[-1] - y[-2]
    span = np.empty_like(t)
    span[1:-1] = t[2:] - t[:-2]
    span[0], span[-1] = t[1] - t[0], t[-1] - t[-2]
    ok = np.isfinite(span) & (span > 0.0)
    np.divide(dy, span[:, None], out=out, where=ok[:, None])
    return out


def _jacobian_velocity(q: FloatArray, qd: FloatArray, arm: TwoLinkParams) -> FloatArray:
    """``ẋ = J(q) q̇`` (m/s) of the 2-link arm for every sample (vectorised
    :meth:`controller.arm.planar2.TwoLinkArm.jacobian`)."""
    q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
    w1, w12 = qd[:, 0], qd[:, 0] + qd[:, 1]
    vx = -arm.l1 * np.sin(q1) * w1 - arm.l2 * np.sin(q12) * w12
    vy = arm.l1 * np.cos(q1) * w1 + arm.l2 * np.cos(q12) * w12
    return np.stack([vx, vy], axis=-1)


def _norm(vectors: FloatArray) -> FloatArray:
    """Euclidean norm of each row of an (n, 2) array."""
    out: FloatArray = np.hypot(vectors[:, 0], vectors[:, 1])
    return out


def _json_ready(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (only reachable with
    absurd inputs whose sums overflow)."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _rms(values: FloatArray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(finite * finite))) if finite.size else None


class _Timing:
    """Intervals, nominal period, gaps and per-sample weights of a time column."""

    def __init__(self, t: FloatArray) -> None:
        n = t.size
        raw = np.diff(t)
        self.h: FloatArray = np.where(np.isfinite(raw) & (raw > 0.0), raw, 0.0)
        positive = self.h[self.h > 0.0]
        self.dt: float | None = float(np.median(positive)) if positive.size else None
        if self.dt is None:
            self.gap = np.zeros(max(n - 1, 0), dtype=bool)
            self.weights: FloatArray = np.ones(n)
        else:
            self.gap = self.h > GAP_FACTOR * self.dt
            self.weights = np.append(np.where(self.gap, self.dt, self.h), self.dt)
        self.duration = float(np.sum(self.h))
        self.gap_s = float(np.sum(self.h[self.gap] - self.dt)) if self.dt is not None else 0.0


# --------------------------------------------------------------------------- SPARC


def sparc(
    speed: FloatArray,
    fs: float,
    *,
    padlevel: int = SPARC_PADLEVEL,
    fc: float = SPARC_MAX_CUTOFF_HZ,
    amplitude_threshold: float = SPARC_AMPLITUDE_THRESHOLD,
) -> float | None:
    """Spectral arc length (SPARC) of a uniformly sampled speed profile (dimensionless).

    Balasubramanian, Melendez-Calderon, Roby-Brami & Burdet (2015), *On the analysis of
    movement smoothness*, J NeuroEng Rehabil 12:112, after Balasubramanian et al. (2012):

    1. ``V(f) = |FFT(v)|`` of the speed ``v`` (m/s) sampled at ``fs`` (Hz), zero-padded to
       ``N = 2^(⌈log2 n⌉ + padlevel)`` points (finer frequency grid, same spectrum);
    2. ``V̂ = V / max V`` (the maximum is ``V(0)`` for a non-negative speed);
    3. the cut-off ``f_c`` is the highest frequency ``f ≤ fc`` with ``V̂(f) ≥
       amplitude_threshold`` (the adaptive cut-off of the 2015 paper);
    4. ``SPARC = −∫₀^{f_c} √((1/f_c)² + (dV̂/df)²) df``, evaluated as the length of the
       polyline through the points ``(f_k / f_c, V̂(f_k))``, ``0 ≤ f_k ≤ f_c``.

    A smooth single reach (minimum-jerk bell) gives about −1.40; every extra sub-movement,
    tremor or arrest lengthens the arc: more negative is less smooth. ``None`` when the
    profile is shorter than 2 samples, not finite, or never moves.
    """
    v = np.asarray(speed, dtype=np.float64)
    if v.size < 2 or not (math.isfinite(fs) and fs > 0.0) or not np.all(np.isfinite(v)):
        return None
    nfft = 1 << (math.ceil(math.log2(v.size)) + padlevel)
    spectrum = np.abs(np.fft.rfft(v, nfft))
    peak = float(np.max(spectrum))
    if not (math.isfinite(peak) and peak > 0.0):
        return None
    spectrum = spectrum / peak
    freqs = np.arange(spectrum.size) * (fs / nfft)
    band = spectrum[freqs <= fc]
    above = np.flatnonzero(band >= amplitude_threshold)
    if above.size == 0 or above[-1] == 0:
        return None
    k = int(above[-1])
    f_sel, v_sel = freqs[: k + 1], band[: k + 1]
    arc = np.sum(np.hypot(np.diff(f_sel) / f_sel[-1], np.diff(v_sel)))
    return -float(arc)


def _session_sparc(speed: FloatArray, t: FloatArray, timing: _Timing) -> float | None:
    """SPARC of the hand-speed profile of the whole session.

    The speed is resampled (linear interpolation) on a uniform grid of the nominal period
    from the first to the last sample, so jitter and gaps do not distort the spectrum, and
    block-averaged when that grid has more than ``SPARC_MAX_POINTS`` points.
    """
    if speed.size < SPARC_MIN_SAMPLES or timing.dt is None:
        return None
    dt = timing.dt
    v = _finite_or_zero(speed)
    span = timing.duration / dt  # periods from the first to the last sample
    if bool(np.all(np.diff(t) > 0.0)) and span <= 4 * speed.size + (1 << 20):
        grid = t[0] + dt * np.arange(math.floor(span + 1e-9) + 1)
        v = np.interp(grid, t, v)
    factor = max(1, math.ceil(v.size / SPARC_MAX_POINTS))
    if factor > 1:
        usable = (v.size // factor) * factor
        v = v[:usable].reshape(-1, factor).mean(axis=1)
    return sparc(v, 1.0 / (dt * factor))


# --------------------------------------------------------------------------- repetitions


def _lap(exercise: Exercise) -> tuple[float, FloatArray]:
    """Length (m) of one lap of the exercise's path and the path's start point (m).

    The lap is the path ``p(φ)``, ``0 ≤ φ ≤ 2π``, of the trajectory the rig builds
    (:func:`controller.paths.trajectories.build_trajectory`), measured as a polyline of
    65 536 chords (relative error below 1e-8 for these smooth paths). For a line this is
    out and back, ``4 × half-length``.
    """
    trajectory = build_trajectory(exercise)
    phi = np.linspace(0.0, 2.0 * math.pi, _LAP_POINTS + 1)
    p, _, _ = trajectory.path(phi)
    return float(np.sum(_norm(np.diff(p, axis=0)))), p[0]


def _repetitions(x_des: FloatArray, exercise: Exercise) -> int:
    """Completed repetitions: the desired point's path length divided by one lap's length.

    Counting starts at the first sample where the desired point is at the start of the
    path (within ``PATH_START_TOLERANCE_M``), which leaves out the approach move that
    brings it there; a lap counts once ``1 − LAP_TOLERANCE`` (99 %) of its length has
    been travelled, ``⌊length / lap + 0.01⌋``. The same rule serves every kind: circle,
    ellipse and figure eight laps are one period of the closed path, a line lap is one
    reach out and back.
    """
    if x_des.shape[0] == 0:
        return 0
    lap, start = _lap(exercise)
    at_start = np.flatnonzero(_norm(x_des - start) <= PATH_START_TOLERANCE_M)
    if at_start.size == 0 or not lap > 0.0:
        return 0
    travelled = _sum(_norm(np.diff(x_des[int(at_start[0]) :], axis=0)))
    laps = travelled / lap + LAP_TOLERANCE
    return math.floor(laps) if math.isfinite(laps) else 0


# --------------------------------------------------------------------------- metrics


def session_metrics(
    samples: NDArray[np.void],
    *,
    exercise: Exercise | Mapping[str, Any] | None = None,
    events: Sequence[Mapping[str, Any]] = (),
    arm: TwoLinkParams | None = None,
) -> dict[str, Any]:
    """JSON-ready figures of merit of one session.

    Parameters
    ----------
    samples
        The session's telemetry, a structured array of
        :data:`controller.protocol.telemetry.SAMPLE_DTYPE`, in recording order (or with at
        least :data:`REQUIRED_FIELDS`, as the stored 50 Hz summaries: the robot's work is
        then ``None``).
    exercise
        The exercise the rig ran (an :class:`~controller.protocol.messages.Exercise` or
        its dict); needed for ``repetitions_completed``.
    events
        The session's events (mappings with at least ``kind``; ``detail`` is the reason).
    arm
        The rig's arm geometry; with it the hand velocity is ``J(q) q̇``, without it the
        finite differences of ``x`` (see the module docstring).

    Returns
    -------
    dict
        ``samples`` (int) — number of samples.
        ``duration_s`` (s) — ``t[-1] − t[0]`` (sum of the positive intervals).
        ``gaps`` (int), ``gap_s`` (s) — intervals longer than 1.5 nominal periods and the
        time they hide.
        ``nonfinite_samples`` (int) — samples with a NaN or infinite field.
        ``velocity_source`` — ``"jacobian"`` or ``"finite_differences"``.
        ``time_fraction`` — ``{"H-DR", "R-DR", "TS-SR", "SS-SR"} →`` fraction of the
        observed time (sample weights of the module docstring) in each region; they sum
        to 1 (all 0 without samples).
        ``rms_error_m``, ``max_error_m`` (m) — RMS and maximum of ``‖x − x_des‖`` over the
        samples (``None`` without samples).
        ``work_patient_J`` (J) — ``∫ f_allowedᵀ ẋ dt``, the work of the force the law let
        act on the patient (the patient's useful work); ``work_patient_raw_J`` (J) —
        ``∫ f_hᵀ ẋ dt`` with the measured human force.
        ``work_robot_J`` (J) — ``∫ τᵀ q̇ dt``, the mechanical work of the motors (``None``
        without ``tau`` and ``qd``);
        ``work_robot_positive_J`` / ``work_robot_negative_J`` (J) — the integrals of
        ``max(τᵀq̇, 0)`` and ``min(τᵀq̇, 0)`` (they add up to ``work_robot_J``).
        ``sector_fraction`` — ``{"kept", "projected", "cancelled"} →`` fraction of the
        samples with ``‖f_h‖ > 0.5 N`` in each interaction sector (all 0 when the patient
        never pushed).
        ``safety_stops`` (int) — stops: events of kind ``safety_stop`` or
        ``emergency_stop``, each counted once until a ``reset`` event (the rig's follow-up
        reports of a latched stop, such as the motor power removed after an emergency
        stop's braking, are the same stop);
        ``faults`` (int) — events of kind ``fault``; ``stop_reasons`` (list of str) — the
        ``detail`` (or the kind when empty) of each of those events, in order.
        ``speed_tracking_rms_m_s`` (m/s) — RMS of ``‖ẋ − ẋ_des‖`` over the samples with
        the session flag set and neither the stop nor the emergency-stop flag (``None``
        for fewer than 2 samples or no such sample).
        ``smoothness_sparc`` (dimensionless, ≤ 0) — :func:`sparc` of the hand speed
        ``‖ẋ‖`` over the whole session, ``None`` for fewer than 100 samples or a hand
        that never moved.
        ``repetitions_completed`` (int) — laps of the desired point, see
        :func:`_repetitions`; ``None`` without an exercise.
    """
    names = set(samples.dtype.names or ())
    if not set(REQUIRED_FIELDS) <= names or (arm is not None and not {"q", "qd"} <= names):
        raise ValueError(
            "samples must be a structured array with the fields of SAMPLE_DTYPE (or at least "
            f"{', '.join(REQUIRED_FIELDS)}; q and qd with an arm)"
        )
    if exercise is not None and not isinstance(exercise, Exercise):
        exercise = Exercise.model_validate(dict(exercise))
    with np.errstate(all="ignore"):  # non-finite values are dealt with explicitly
        return _session_metrics(np.ravel(samples), exercise, events, arm)


def _session_metrics(
    samples: NDArray[np.void],
    exercise: Exercise | None,
    events: Sequence[Mapping[str, Any]],
    arm: TwoLinkParams | None,
) -> dict[str, Any]:
    n = int(samples.shape[0])

    names = set(samples.dtype.names or ())
    t = _column(samples, "t")
    x, x_des = _column(samples, "x"), _column(samples, "x_des")
    f_h, f_allowed = _column(samples, "f_h"), _column(samples, "f_allowed")
    robot = {"q", "qd", "tau"} <= names
    region = np.ascontiguousarray(samples["region"])  # u1 codes
    sector = np.ascontiguousarray(samples["sector"])  # u1 codes
    flags = np.ascontiguousarray(samples["flags"])  # u2 bits
    timing = _Timing(t)

    bad = np.zeros(n, dtype=bool)
    for name in (f for f in _FLOAT_FIELDS if f in names):
        finite = np.isfinite(samples[name])
        bad |= ~finite.all(axis=tuple(range(1, finite.ndim))) if finite.ndim > 1 else ~finite
    nonfinite = int(np.count_nonzero(bad))

    # time in each region, as fractions of the observed time
    valid_region = (region >= 0) & (region < len(REGION_NAMES))
    observed = float(np.sum(timing.weights[valid_region]))
    time_fraction = {
        name: float(np.sum(timing.weights[region == code]) / observed) if observed > 0 else 0.0
        for code, name in enumerate(REGION_NAMES)
    }

    # tracking error
    error = _norm(x - x_des)
    finite_error = error[np.isfinite(error)]
    rms_error = _rms(error)
    max_error = float(np.max(finite_error)) if finite_error.size else None

    # hand velocity, work
    if arm is not None:
        velocity = _jacobian_velocity(_column(samples, "q"), _column(samples, "qd"), arm)
        work_patient = _trapezoid(np.sum(f_allowed * velocity, axis=1), timing.h)
        work_patient_raw = _trapezoid(np.sum(f_h * velocity, axis=1), timing.h)
    else:
        velocity = _central_difference(x, t)
        dx = np.diff(x, axis=0)
        work_patient = _sum(np.sum(0.5 * (f_allowed[:-1] + f_allowed[1:]) * dx, axis=1))
        work_patient_raw = _sum(np.sum(0.5 * (f_h[:-1] + f_h[1:]) * dx, axis=1))
    work_robot = work_robot_positive = work_robot_negative = None
    if robot:
        robot_power = np.sum(_column(samples, "tau") * _column(samples, "qd"), axis=1)
        work_robot = _trapezoid(robot_power, timing.h)
        work_robot_positive = _trapezoid(np.maximum(robot_power, 0.0), timing.h)
        work_robot_negative = _trapezoid(np.minimum(robot_power, 0.0), timing.h)

    # interaction sectors while the patient pushes
    pushing = _norm(f_h) > PUSH_THRESHOLD_N
    counted = pushing & (sector >= 0) & (sector < len(SECTOR_NAMES))
    total_pushing = int(np.count_nonzero(counted))
    sector_fraction = {
        name: int(np.count_nonzero(counted & (sector == code))) / total_pushing
        if total_pushing
        else 0.0
        for code, name in enumerate(SECTOR_NAMES)
    }

    # events
    safety_stops = faults = 0
    stop_reasons: list[str] = []
    latched = False
    for event in events:
        kind = str(event.get("kind", ""))
        if kind == "reset":
            latched = False
            continue
        if kind in _STOP_KINDS:
            safety_stops += 0 if latched else 1
            latched = True
        elif kind in _FAULT_KINDS:
            faults += 1
        else:
            continue
        stop_reasons.append(str(event.get("detail") or kind))

    # speed tracking while the session runs
    speed_tracking: float | None = None
    if n >= 2:
        running = ((flags & FLAG_SESSION) != 0) & ((flags & (FLAG_STOPPED | FLAG_ESTOP)) == 0)
        mismatch = velocity - _central_difference(x_des, t)
        speed_tracking = _rms(_norm(mismatch[running])) if np.any(running) else None

    speed = _norm(velocity)
    result = {
        "samples": n,
        "duration_s": timing.duration,
        "gaps": int(np.count_nonzero(timing.gap)),
        "gap_s": timing.gap_s,
        "nonfinite_samples": nonfinite,
        "velocity_source": "jacobian" if arm is not None else "finite_differences",
        "time_fraction": time_fraction,
        "rms_error_m": rms_error,
        "max_error_m": max_error,
        "work_patient_J": work_patient,
        "work_patient_raw_J": work_patient_raw,
        "work_robot_J": work_robot,
        "work_robot_positive_J": work_robot_positive,
        "work_robot_negative_J": work_robot_negative,
        "sector_fraction": sector_fraction,
        "safety_stops": safety_stops,
        "faults": faults,
        "stop_reasons": stop_reasons,
        "speed_tracking_rms_m_s": speed_tracking,
        "smoothness_sparc": _session_sparc(speed, t, timing),
        "repetitions_completed": None if exercise is None else _repetitions(x_des, exercise),
    }
    out: dict[str, Any] = _json_ready(result)
    return out
