"""What-if replay: a patient model fitted to a stored session, driven through the simulator
with other law parameters.

The fitted model (:class:`FittedPatient`)
-----------------------------------------
The recorded human force is explained, sample by sample, as ::

    f_h = Σ_b h_b(φ)·(a_b τ(φ) + c_b ν(φ))          phase-dependent push, path frame
          − K·(x − x_des) − D·(ẋ − ẋ_des)            pull toward the desired point
          − g·max(0, ‖ẋ‖ − v_s)·ẋ/‖ẋ‖                  spasticity-like resistance
          + A sin(2πf t) + B cos(2πf t)              tremor (when one stands out)
          + e(t)                                     involuntary events (spikes), replayed

``φ`` is the phase of the desired point on the exercise path (found by tracking the nearest
point of the path along the recording), ``τ, ν`` the path's unit tangent and left normal at
``φ``, ``h_b`` periodic hat functions on ``BINS`` equal phase bins. ``K, D, g ≥ 0`` and the
bin forces ``a_b, c_b`` come from one linear least-squares fit (``K, D, g`` kept
non-negative by an active set) over the recording averaged in blocks of about 10 ms,
leaving out stopped samples and the approach to the path; ``v_s`` is the best of a few
thresholds; the tremor frequency is the residual's spectral peak between 2 and 15 Hz when
it stands ``TREMOR_PEAK`` times above the band's median. Blocks whose residual exceeds
``EVENT_SIGMA`` robust standard deviations (and ``EVENT_MIN_N``) are *events*: left out of
the fit and replayed as an open-loop force at the same moment of the exercise.

This is exactly the simulator's patient interface (``controller.sim.patients``): a spring
``K`` and damper ``D`` toward the desired path, an open-loop force and a spastic term, so
the replay runs the same compiled loop, law and plant as every other simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import NDArray

from controller.analysis.metrics import session_metrics
from controller.law import LawParams
from controller.paths.trajectories import Trajectory, TrajectorySample
from controller.protocol.messages import Exercise
from controller.protocol.telemetry import FLAG_ESTOP, FLAG_SESSION, FLAG_STOPPED
from controller.sim import patients as pt
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM, simulate
from controller.sim.telemetry import samples_from_sim

__all__ = [
    "BINS",
    "FitError",
    "FittedPatient",
    "Recording",
    "fit_patient",
    "replay",
    "what_if",
]

FloatArray = NDArray[np.float64]

#: Phase bins of the path-frame push.
BINS = 24
#: Knots of the slow drift of the push over the session: at most this many, at least
#: DRIFT_MIN_S apart (s).
DRIFT_KNOTS = 40
DRIFT_MIN_S = 8.0
#: Points of the path polyline the phase tracker searches.
PATH_POINTS = 4096
#: Phases per turn of the tangent table of a replay's open-loop force.
FRAME_POINTS = 8192
#: A desired point farther than this from the path (m) is off it (the approach move).
ON_PATH_M = 0.005
#: Target length of a fitting block (s) and the most blocks a fit uses.
BLOCK_S = 0.01
MAX_BLOCKS = 60_000
#: Spasticity thresholds tried (m/s).
SPASTIC_THRESHOLDS = (0.03, 0.06, 0.1, 0.15)
#: A tremor is fitted when its spectral peak is this many times the band's median power.
TREMOR_PEAK = 25.0
TREMOR_BAND_HZ = (2.0, 15.0)
#: ... and when its amplitude on one axis reaches this (N).
TREMOR_MIN_N = 0.5
#: Event blocks: residual above this many robust standard deviations and this many newtons.
EVENT_SIGMA = 6.0
EVENT_MIN_N = 5.0
#: Replay period (s) and log decimation: metrics from every LOG_EVERY-th period (50 Hz,
#: the rate of the stored summaries the recording's metrics come from).
REPLAY_DT = 1e-3
LOG_EVERY = 20
#: Longest replay (s): the simulator's own limit.
MAX_REPLAY_S = 3600.0
_RIDGE = 1e-6


class FitError(ValueError):
    """The session cannot be fitted (too short, no exercise, no usable samples)."""


# --------------------------------------------------------------------------- phase


@numba.njit(cache=True)
def _track_phase(px: FloatArray, py: FloatArray, x: FloatArray, y: FloatArray) -> NDArray[Any]:
    """Index of the polyline point nearest to each ``(x, y)``: global search for the first
    point, then a window around the previous index (continuity through crossings)."""
    m = px.shape[0]
    n = x.shape[0]
    out = np.empty(n, dtype=np.int64)
    best, arg = np.inf, 0
    for j in range(m):
        d = (px[j] - x[0]) ** 2 + (py[j] - y[0]) ** 2
        if d < best:
            best, arg = d, j
    out[0] = arg
    window = 96
    for i in range(1, n):
        prev = out[i - 1]
        best, arg = np.inf, prev
        for o in range(-window, window + 1):
            j = (prev + o) % m
            d = (px[j] - x[i]) ** 2 + (py[j] - y[i]) ** 2
            if d < best:
                best, arg = d, j
        out[i] = arg
    return out


def path_phase(trajectory: Trajectory, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Phase ``φ ∈ [0, 2π)`` (rad) of the path point nearest to each of ``points`` (n, 2)
    along a continuous track, and the distance to it (m)."""
    phi = np.linspace(0.0, 2.0 * math.pi, PATH_POINTS, endpoint=False)
    p, _, _ = trajectory.path(phi)
    px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    idx = _track_phase(
        px, py, np.ascontiguousarray(points[:, 0]), np.ascontiguousarray(points[:, 1])
    )
    dist = np.hypot(px[idx] - points[:, 0], py[idx] - points[:, 1])
    return phi[idx], dist


def _frame(trajectory: Trajectory, phi: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit tangent and left normal of the path at ``phi``."""
    _, dp, _ = trajectory.path(phi)
    norm = np.hypot(dp[:, 0], dp[:, 1])
    tangent = dp / np.where(norm > 1e-12, norm, 1.0)[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    return tangent, normal


def _hats(phi: FloatArray, bins: int) -> FloatArray:
    """Periodic linear hat functions of ``phi`` on ``bins`` equal bins, (n, bins), rows
    summing to 1."""
    pos = (phi % (2.0 * math.pi)) / (2.0 * math.pi) * bins
    lo = np.floor(pos).astype(np.int64) % bins
    u = pos - np.floor(pos)
    out = np.zeros((phi.size, bins))
    rows = np.arange(phi.size)
    out[rows, lo] = 1.0 - u
    out[rows, (lo + 1) % bins] += u
    return out


def _hat_interp(phi: FloatArray, values: FloatArray) -> FloatArray:
    """``Σ_b h_b(φ)·values[b]`` without the dense (n, bins) matrix of :func:`_hats`."""
    bins = values.shape[0]
    pos = (phi % (2.0 * math.pi)) / (2.0 * math.pi) * bins
    floor = np.floor(pos)
    lo = floor.astype(np.int64) % bins
    u = pos - floor
    out: FloatArray = values[lo] * (1.0 - u) + values[(lo + 1) % bins] * u
    return out


def _drift_knots(duration: float) -> FloatArray:
    """Knot times (s) of the slow drift: equally spaced from 0 to ``duration``."""
    count = int(min(DRIFT_KNOTS, max(2, math.floor(duration / DRIFT_MIN_S) + 1)))
    out: FloatArray = np.linspace(0.0, max(duration, 1e-9), count)
    return out


def _time_hats(t: FloatArray, knots: FloatArray) -> FloatArray:
    """Linear hat functions of ``t`` on ``knots`` (n, knots), constant beyond the ends."""
    out = np.zeros((t.size, knots.size))
    for j in range(knots.size):
        unit = np.zeros(knots.size)
        unit[j] = 1.0
        out[:, j] = np.interp(t, knots, unit)
    return out


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True, eq=False)
class FittedPatient(pt.PatientModel):
    """A patient model fitted to one recorded session (see the module docstring).

    Attributes are SI: ``push`` (BINS, 2) tangential and normal force per phase bin (N);
    ``drift_t`` (s after the path's start) and ``drift`` (N, tangential and normal) the slow
    change of that push over the session (linear between knots); ``stiffness`` (N/m),
    ``damping`` (N·s/m), ``spastic_gain`` (N·s/m),
    ``spastic_threshold`` (m/s); ``tremor`` ``(f Hz, A_x, B_x, A_y, B_y N)`` or ``None``;
    ``event_t`` (s after the path's start) and ``event_f`` (N, world frame) the replayed
    events, ``time_shift`` (s) the recording's time of the path's start (tremor phase).
    """

    name: ClassVar[str] = "fitted"

    trajectory: Trajectory
    push: FloatArray
    stiffness: float
    damping: float
    spastic_gain: float = 0.0
    spastic_threshold: float = 0.0
    drift_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    drift: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    tremor: tuple[float, float, float, float, float] | None = None
    event_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    event_f: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    time_shift: float = 0.0

    def open_loop(self, t: FloatArray, phi: FloatArray) -> FloatArray:
        """The phase push, tremor and events at times ``t`` (s after the path's start)."""
        tangent, normal = _frame(self.trajectory, phi)
        along, across = _hat_interp(phi, self.push[:, 0]), _hat_interp(phi, self.push[:, 1])
        if self.drift_t.size:
            along = along + np.interp(t, self.drift_t, self.drift[:, 0])
            across = across + np.interp(t, self.drift_t, self.drift[:, 1])
        force: FloatArray = along[:, None] * tangent + across[:, None] * normal
        if self.tremor is not None:
            f, ax, bx, ay, by = self.tremor
            arg = 2.0 * math.pi * f * (t + self.time_shift)
            s, c = np.sin(arg), np.cos(arg)
            force[:, 0] += ax * s + bx * c
            force[:, 1] += ay * s + by * c
        if self.event_t.size:
            inside = (t >= self.event_t[0]) & (t <= self.event_t[-1])
            if np.any(inside):
                for j in range(2):
                    force[inside, j] += np.interp(t[inside], self.event_t, self.event_f[:, j])
        return force

    def open_loop_fast(self, t: FloatArray, phi: FloatArray) -> FloatArray:
        """:meth:`open_loop` in one compiled pass (what a replay's million steps use): the
        path's tangent from a table of ``FRAME_POINTS`` phases, interpolated; the rest as
        :meth:`open_loop`. ``t`` increasing (s), ``phi`` (rad)."""
        grid = np.linspace(0.0, 2.0 * math.pi, FRAME_POINTS + 1)
        tangent, _ = _frame(self.trajectory, grid)
        f, ax, bx, ay, by = self.tremor if self.tremor is not None else (0.0,) * 5
        out = np.empty((t.size, 2))
        _open_loop_kernel(
            np.ascontiguousarray(t, dtype=np.float64),
            np.ascontiguousarray(phi, dtype=np.float64),
            np.ascontiguousarray(tangent),
            np.ascontiguousarray(self.push, dtype=np.float64),
            np.ascontiguousarray(self.drift_t, dtype=np.float64),
            np.ascontiguousarray(self.drift, dtype=np.float64).reshape(-1, 2),
            np.array([f, ax, bx, ay, by, self.time_shift]),
            np.ascontiguousarray(self.event_t, dtype=np.float64),
            np.ascontiguousarray(self.event_f, dtype=np.float64).reshape(-1, 2),
            out,
        )
        return out

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> pt.PatientDrive:
        phi, _, _ = self.trajectory.phase(t)
        n = t.size
        return pt.PatientDrive(
            x_int=desired.x,
            xd_int=desired.xd,
            k_int=np.full(n, self.stiffness),
            d_int=np.full(n, self.damping),
            f_ext=self.open_loop_fast(t, phi),
            spastic_gain=self.spastic_gain,
            spastic_threshold=self.spastic_threshold,
        )

    def summary(self) -> dict[str, Any]:
        """JSON-ready parameters (the push as its mean and peak magnitudes)."""
        mag = np.hypot(self.push[:, 0], self.push[:, 1])
        return {
            "stiffness_N_per_m": self.stiffness,
            "damping_N_s_per_m": self.damping,
            "spastic_gain_N_s_per_m": self.spastic_gain,
            "spastic_threshold_m_s": self.spastic_threshold,
            "push_mean_tangential_N": float(np.mean(self.push[:, 0])),
            "push_mean_normal_N": float(np.mean(self.push[:, 1])),
            "push_peak_N": float(np.max(mag)) if mag.size else 0.0,
            "tremor_hz": None if self.tremor is None else self.tremor[0],
            "tremor_amplitude_N": None
            if self.tremor is None
            else float(math.hypot(*self.tremor[1:3]) + math.hypot(*self.tremor[3:5])) / 2.0,
            "events": int(_count_runs(self.event_t)),
        }


@numba.njit(cache=True)
def _interp_at(x: float, xp: FloatArray, fp: FloatArray, j: int) -> tuple[float, float, int]:
    """``np.interp`` of the two columns of ``fp`` (K, 2) at ``x`` (constant beyond the ends),
    searching forward from index ``j`` (``x`` increases from call to call); returns the
    two values and the index to start from next time."""
    k = xp.shape[0]
    if x <= xp[0]:
        return fp[0, 0], fp[0, 1], 0
    if x >= xp[k - 1]:
        return fp[k - 1, 0], fp[k - 1, 1], j
    while j + 1 < k - 1 and xp[j + 1] <= x:
        j += 1
    span = xp[j + 1] - xp[j]
    u = (x - xp[j]) / span if span > 0.0 else 0.0
    return (
        fp[j, 0] + u * (fp[j + 1, 0] - fp[j, 0]),
        fp[j, 1] + u * (fp[j + 1, 1] - fp[j, 1]),
        j,
    )


@numba.njit(cache=True)
def _open_loop_kernel(
    t: FloatArray,
    phi: FloatArray,
    tangent: FloatArray,
    push: FloatArray,
    drift_t: FloatArray,
    drift: FloatArray,
    tremor: FloatArray,
    event_t: FloatArray,
    event_f: FloatArray,
    out: FloatArray,
) -> None:
    """The open-loop force of :meth:`FittedPatient.open_loop` into ``out`` (n, 2), N.

    ``tangent`` (M + 1, 2) the path's unit tangent at ``M + 1`` equal phases over one turn
    (linear interpolation, normalised); ``tremor`` ``(f Hz, A_x, B_x, A_y, B_y, time
    shift s)`` with ``f = 0`` for none; ``t`` increasing (s)."""
    two_pi = 2.0 * math.pi
    bins = push.shape[0]
    m = tangent.shape[0] - 1
    jd = 0
    je = 0
    for i in range(t.shape[0]):
        p = phi[i] % two_pi
        pos = p / two_pi * m
        k = min(int(pos), m - 1)  # pos >= 0
        u = pos - k
        tx = tangent[k, 0] + u * (tangent[k + 1, 0] - tangent[k, 0])
        ty = tangent[k, 1] + u * (tangent[k + 1, 1] - tangent[k, 1])
        norm = math.sqrt(tx * tx + ty * ty)
        if norm > 1e-12:
            tx /= norm
            ty /= norm
        pos = p / two_pi * bins
        floor = math.floor(pos)
        lo = int(floor) % bins
        hi = (lo + 1) % bins
        u = pos - floor
        along = push[lo, 0] * (1.0 - u) + push[hi, 0] * u
        across = push[lo, 1] * (1.0 - u) + push[hi, 1] * u
        if drift_t.shape[0] > 0:
            da, dc, jd = _interp_at(t[i], drift_t, drift, jd)
            along += da
            across += dc
        fx = along * tx - across * ty
        fy = along * ty + across * tx
        if tremor[0] > 0.0:
            arg = two_pi * tremor[0] * (t[i] + tremor[5])
            s = math.sin(arg)
            c = math.cos(arg)
            fx += tremor[1] * s + tremor[2] * c
            fy += tremor[3] * s + tremor[4] * c
        if event_t.shape[0] > 0 and event_t[0] <= t[i] <= event_t[-1]:
            ex, ey, je = _interp_at(t[i], event_t, event_f, je)
            fx += ex
            fy += ey
        out[i, 0] = fx
        out[i, 1] = fy


def _count_runs(event_t: FloatArray) -> int:
    """Separate events among the replayed event samples (gaps > 50 ms split them)."""
    if event_t.size == 0:
        return 0
    return int(1 + np.count_nonzero(np.diff(event_t) > 0.05))


# --------------------------------------------------------------------------- fitting


@dataclass(frozen=True)
class Recording:
    """The part of a stored session a replay reproduces: from the path's start to the end.

    ``samples`` the recorded telemetry from the path's start; ``t_start`` its first time
    (s, rig clock); ``duration`` (s); ``start_offset`` hand minus desired point there (m).
    """

    samples: NDArray[np.void]
    t_start: float
    duration: float
    start_offset: tuple[float, float]


@dataclass(frozen=True)
class Fit:
    """A fitted model, its recording, and how well the force model explains the samples:
    ``r2`` (fraction of the force variance explained), ``rms_residual_n``, ``blocks``."""

    model: FittedPatient
    recording: Recording
    r2: float
    rms_residual_n: float
    blocks: int

    def quality(self) -> dict[str, Any]:
        return {
            "force_r2": self.r2,
            "force_rms_residual_N": self.rms_residual_n,
            "blocks": self.blocks,
            "model": self.model.summary(),
        }


def _blocks(samples: NDArray[np.void], size: int) -> dict[str, FloatArray]:
    """Block means of time, positions and force; a block is usable when every sample in it
    runs the session without a stop."""
    n = (samples.size // size) * size
    s = samples[:n]

    def mean(name: str) -> FloatArray:
        col = np.asarray(s[name], dtype=np.float64)
        shaped = col.reshape(n // size, size, *col.shape[1:])
        out: FloatArray = shaped.mean(axis=1)
        return out

    flags = s["flags"].reshape(n // size, size)
    running = ((flags & FLAG_SESSION) != 0) & ((flags & (FLAG_STOPPED | FLAG_ESTOP)) == 0)
    out = {name: mean(name) for name in ("t", "x", "x_des", "f_h")}
    out["ok"] = running.all(axis=1).astype(np.float64)
    return out


def _velocity(y: FloatArray, t: FloatArray) -> FloatArray:
    out: FloatArray = np.gradient(y, t, axis=0) if y.shape[0] > 1 else np.zeros_like(y)
    return out


def _spastic_column(v: FloatArray, threshold: float) -> FloatArray:
    """``max(0, ‖v‖ − v_s)·v/‖v‖`` per block (n, 2)."""
    speed = np.hypot(v[:, 0], v[:, 1])
    scale = np.where(speed > threshold, (speed - threshold) / np.where(speed > 0, speed, 1.0), 0.0)
    out: FloatArray = v * scale[:, None]
    return out


def _solve(
    gram: FloatArray, rhs: FloatArray, yy: float, nonneg: list[int], bins: int, drift: int = 0
) -> tuple[FloatArray, float]:
    """Least squares from the normal equations (``gram = AᵀA``, ``rhs = Aᵀy``, ``yy = yᵀy``)
    with a small ridge on the bin forces; the columns ``nonneg`` are kept ≥ 0 (those that
    come out negative are fixed at 0 and the rest solved again). Returns the coefficients
    and the residual sum of squares."""
    cols = gram.shape[0]
    active = np.ones(cols, dtype=bool)
    coef = np.zeros(cols)
    scale = float(np.trace(gram)) / max(1, cols)
    ridge = np.zeros(cols)
    ridge[: 2 * bins] = _RIDGE * scale
    ridge[2 * bins + 3 : 2 * bins + 3 + drift] = _RIDGE * scale
    for _ in range(len(nonneg) + 1):
        idx = np.flatnonzero(active)
        g = gram[np.ix_(idx, idx)] + np.diag(ridge[idx])
        coef = np.zeros(cols)
        coef[idx] = np.linalg.lstsq(g, rhs[idx], rcond=None)[0]
        bad = [i for i in nonneg if active[i] and coef[i] < 0.0]
        if not bad:
            break
        active[bad] = False
    sse = float(yy - 2.0 * coef @ rhs + coef @ gram @ coef)
    return coef, max(sse, 0.0)


def recording_of(samples: NDArray[np.void], trajectory: Trajectory) -> Recording:
    """The part of ``samples`` from the first sample whose desired point is on the path."""
    if samples.size < 200:
        raise FitError(f"the session has {samples.size} samples; a replay needs at least 200")
    step = max(1, samples.size // 20_000)
    probe = np.asarray(samples["x_des"][::step], dtype=np.float64)
    _, dist = path_phase(trajectory, probe)
    on = np.flatnonzero(dist <= ON_PATH_M)
    if on.size == 0:
        raise FitError("the desired point never reaches the exercise's path in this session")
    first = int(on[0]) * step
    part = samples[first:]
    t = np.asarray(part["t"], dtype=np.float64)
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    if duration < 1.0:
        raise FitError(f"the exercise part of the session lasts {duration:.2f} s; at least 1 s")
    offset = np.asarray(part["x"][0], dtype=np.float64) - np.asarray(part["x_des"][0])
    offset = np.clip(offset, -0.05, 0.05)
    return Recording(part, float(t[0]), duration, (float(offset[0]), float(offset[1])))


def fit_patient(samples: NDArray[np.void], exercise: Exercise) -> Fit:
    """Fit :class:`FittedPatient` to a session's samples (see the module docstring)."""
    trajectory = exercise.path()
    rec = recording_of(samples, trajectory)
    part = rec.samples
    t_all = np.asarray(part["t"], dtype=np.float64)
    period = float(np.median(np.diff(t_all))) if t_all.size > 1 else 1e-3
    size = max(1, round(BLOCK_S / max(period, 1e-6)), math.ceil(part.size / MAX_BLOCKS))
    b = _blocks(part, size)
    t = b["t"] - rec.t_start
    phi, dist = path_phase(trajectory, b["x_des"])
    ok = (b["ok"] > 0.5) & (dist <= ON_PATH_M)
    if np.count_nonzero(ok) < 50:
        raise FitError("too few samples of the exercise without a stop to fit a patient")
    v = _velocity(b["x"], b["t"])
    v_des = _velocity(b["x_des"], b["t"])
    tangent, normal = _frame(trajectory, phi)
    hats = _hats(phi, BINS)
    e, ev = b["x"] - b["x_des"], v - v_des
    n = t.size

    spastic_col = 2 * BINS + 2
    knots = _drift_knots(float(t[-1]) if n else 0.0)
    drift_hats = _time_hats(t, knots)
    n_drift = knots.size

    d0 = 2 * BINS + 3
    base = np.zeros((2 * n, d0 + 2 * n_drift))
    for j, rows in enumerate((slice(0, None, 2), slice(1, None, 2))):
        base[rows, :BINS] = hats * tangent[:, j : j + 1]
        base[rows, BINS : 2 * BINS] = hats * normal[:, j : j + 1]
        base[rows, 2 * BINS] = -e[:, j]
        base[rows, 2 * BINS + 1] = -ev[:, j]
        base[rows, d0 : d0 + n_drift] = drift_hats * tangent[:, j : j + 1]
        base[rows, d0 + n_drift : d0 + 2 * n_drift] = drift_hats * normal[:, j : j + 1]
    # ``base``: the design matrix without the tremor, rows x, y alternating per block; its
    # spastic column stays 0 (the column of each threshold is handled on its own).
    del hats, drift_hats

    def tremor_block(tremor_hz: float) -> FloatArray:
        """The tremor's four columns (sin, cos on x; sin, cos on y)."""
        arg = 2.0 * math.pi * tremor_hz * (t + rec.t_start)
        out = np.zeros((2 * n, 4))
        out[0::2, 0], out[0::2, 1] = np.sin(arg), np.cos(arg)
        out[1::2, 2], out[1::2, 3] = np.sin(arg), np.cos(arg)
        return out

    spastic = {thr: -_spastic_column(v, thr).reshape(-1) for thr in SPASTIC_THRESHOLDS}
    target_all = b["f_h"].reshape(-1)
    nonneg = [2 * BINS, 2 * BINS + 1, spastic_col]
    # One product over every usable block (the costly step); a fit without some of them
    # (the events) takes their rows' share back out.
    usable = base[np.repeat(ok, 2)]
    gram_ok = usable.T @ usable
    del usable

    def fit_once(
        use: NDArray[np.bool_], tremor_hz: float | None
    ) -> tuple[FloatArray, FloatArray, float]:
        """Coefficients, residual (n, 2) and spastic threshold of the best threshold, over
        the blocks ``use`` (a subset of ``ok``)."""
        w = np.repeat(use, 2).astype(np.float64)
        yw = target_all * w
        gram = gram_ok.copy()
        dropped = np.repeat(ok & ~use, 2)
        if np.any(dropped):
            part = base[dropped]
            gram -= part.T @ part
        rhs = base.T @ yw
        yy = float(yw @ target_all)
        trem = None if tremor_hz is None else tremor_block(tremor_hz)
        if trem is not None:
            tw = trem * w[:, None]
            cross = base.T @ tw
            gram = np.block([[gram, cross], [cross.T, trem.T @ tw]])
            rhs = np.concatenate([rhs, trem.T @ yw])
        best: tuple[FloatArray, float, float] | None = None
        for threshold in SPASTIC_THRESHOLDS:
            col = spastic[threshold]
            cw = col * w
            across = base.T @ cw
            if trem is not None:
                across = np.concatenate([across, trem.T @ cw])
            gram[:, spastic_col] = gram[spastic_col, :] = across
            gram[spastic_col, spastic_col] = col @ cw
            rhs[spastic_col] = col @ yw
            coef, sse = _solve(gram, rhs, yy, nonneg, BINS, 2 * n_drift)
            if best is None or sse < best[1] * (1.0 - 1e-3):
                best = (coef, sse, threshold)
        assert best is not None
        coef, _, threshold = best
        model = base @ coef[: base.shape[1]] + spastic[threshold] * coef[spastic_col]
        if trem is not None:
            model += trem @ coef[base.shape[1] :]
        residual = (target_all - model).reshape(n, 2)
        return coef, residual, threshold

    use = ok.copy()
    coef, residual, threshold = fit_once(use, None)
    tremor_hz = _tremor_frequency(residual, use, 1.0 / (size * period))
    events = np.zeros(n, dtype=bool)
    for _ in range(2):
        coef, residual, threshold = fit_once(use & ~events, tremor_hz)
        events = _event_blocks(residual, ok)
    fitted = use & ~events
    res = residual[fitted]
    centred = b["f_h"][fitted] - b["f_h"][fitted].mean(axis=0)
    sst = float(np.sum(centred * centred))
    sse = float(np.sum(res * res))
    r2 = 1.0 - sse / sst if sst > 0 else 0.0
    tremor = None
    if tremor_hz is not None:
        k = 2 * BINS + 3 + 2 * n_drift
        ax, bx, ay, by = (float(c) for c in coef[k : k + 4])
        if max(math.hypot(ax, bx), math.hypot(ay, by)) >= TREMOR_MIN_N:
            tremor = (tremor_hz, ax, bx, ay, by)
    ev_t, ev_f = _event_forces(t, residual, events)
    model = FittedPatient(
        trajectory=trajectory,
        push=coef[: 2 * BINS].reshape(2, BINS).T.copy(),
        stiffness=float(coef[2 * BINS]),
        damping=float(coef[2 * BINS + 1]),
        spastic_gain=float(coef[2 * BINS + 2]),
        spastic_threshold=float(threshold) if coef[2 * BINS + 2] > 0 else 0.0,
        drift_t=knots,
        drift=coef[2 * BINS + 3 : 2 * BINS + 3 + 2 * n_drift].reshape(2, n_drift).T.copy(),
        tremor=tremor,
        event_t=ev_t,
        event_f=ev_f,
        time_shift=rec.t_start,
    )
    return Fit(model, rec, float(r2), math.sqrt(sse / max(1, res.shape[0])), int(n))


def _tremor_frequency(residual: FloatArray, use: NDArray[np.bool_], fs: float) -> float | None:
    """The residual's spectral peak in the tremor band (Hz), if it stands out."""
    lo, hi = TREMOR_BAND_HZ
    hi = min(hi, 0.4 * fs)
    if residual.shape[0] < 256 or hi <= lo:
        return None
    r = np.where(use[:, None], residual, 0.0)
    spectrum = np.abs(np.fft.rfft(r, axis=0)) ** 2
    power = spectrum.sum(axis=1)
    freqs = np.fft.rfftfreq(r.shape[0], 1.0 / fs)
    band = (freqs >= lo) & (freqs <= hi)
    if not np.any(band):
        return None
    idx = np.flatnonzero(band)
    peak = idx[int(np.argmax(power[idx]))]
    median = float(np.median(power[idx]))
    if median <= 0.0 or power[peak] < TREMOR_PEAK * median:
        return None
    # refine by the power-weighted mean of the peak and its neighbours
    nb = np.arange(max(peak - 1, 0), min(peak + 2, freqs.size))
    return float(np.sum(freqs[nb] * power[nb]) / np.sum(power[nb]))


def _event_blocks(residual: FloatArray, ok: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Blocks with an outlying residual (and their neighbours): involuntary events."""
    mag = np.hypot(residual[:, 0], residual[:, 1])
    if not np.any(ok):
        return np.zeros(mag.size, dtype=bool)
    med = float(np.median(mag[ok]))
    sigma = 1.4826 * float(np.median(np.abs(mag[ok] - med))) + 1e-9
    hot = mag > max(med + EVENT_SIGMA * sigma, EVENT_MIN_N)
    grown = hot.copy()
    for shift in (1, 2):
        grown[shift:] |= hot[:-shift]
        grown[:-shift] |= hot[shift:]
    return grown


def _event_forces(
    t: FloatArray, residual: FloatArray, events: NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray]:
    """Times and forces of the event blocks, with zero force at each event's edges, so the
    interpolated force is zero outside them."""
    if not np.any(events):
        return np.zeros(0), np.zeros((0, 2))
    times: list[float] = []
    forces: list[FloatArray] = []
    idx = np.flatnonzero(events)
    starts = np.r_[0, np.flatnonzero(np.diff(idx) > 1) + 1]
    ends = np.r_[starts[1:], idx.size]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.01
    for a, z in zip(starts, ends, strict=True):
        run = idx[a:z]
        times.append(float(t[run[0]] - dt))
        forces.append(np.zeros(2))
        times.extend(float(x) for x in t[run])
        forces.extend(residual[run])
        times.append(float(t[run[-1]] + dt))
        forces.append(np.zeros(2))
    return np.asarray(times), np.asarray(forces)


# --------------------------------------------------------------------------- replay


def replay(fit: Fit, params: LawParams, *, seed: int = 0) -> NDArray[np.void]:
    """Simulate the recording's exercise with ``params`` and the fitted patient; the result
    as telemetry samples (one per ``LOG_EVERY`` control periods, rig time of the recording).
    The law runs as on a rig whose friction is not identified (no feed-forward), as the
    patient model was fitted: the recordings a what-if is asked of (the demo's history, rigs
    without a friction model) were made so."""
    duration = min(fit.recording.duration, MAX_REPLAY_S)
    result = simulate(
        params,
        fit.model.trajectory,
        fit.model,
        duration=max(duration, 10 * REPLAY_DT),
        plant=PlantParams(arm=TRUE_ARM),
        dt=REPLAY_DT,
        seed=seed,
        start_offset=fit.recording.start_offset,
        name="what-if",
        log_every=LOG_EVERY,
        friction=None,
    )
    return samples_from_sim(result, t0=fit.recording.t_start)


#: The figures of :func:`~controller.analysis.metrics.session_metrics` a what-if compares.
WINDOW_KEYS = (
    "time_fraction", "rms_error_m", "max_error_m", "work_patient_J", "smoothness_sparc",
    "duration_s",
)  # fmt: skip


def _stop_time(samples: NDArray[np.void]) -> tuple[float | None, bool]:
    """Seconds from the first sample to the first stopped one (``None``: none), and whether
    that stop was an emergency stop (pressed by a person, not the rig's own safety stop)."""
    flags = samples["flags"]
    stopped = np.flatnonzero((flags & (FLAG_STOPPED | FLAG_ESTOP)) != 0)
    if stopped.size == 0:
        return None, False
    first = int(stopped[0])
    return float(samples["t"][first] - samples["t"][0]), bool(flags[first] & FLAG_ESTOP)


def window_metrics(samples: NDArray[np.void]) -> dict[str, Any]:
    """The metrics a what-if compares, from samples at a uniform rate (the stored 50 Hz
    summaries, or the replay logged at 50 Hz), computed by the one analytics layer
    (:func:`controller.analysis.metrics.session_metrics`, with the same rules as a stored
    session's): ``time_fraction`` per region, ``rms_error_m`` and ``max_error_m`` (m,
    distance to the desired point), ``work_patient_J`` (J, of the allowed force),
    ``smoothness_sparc`` (SPARC of the hand speed), ``duration_s``; and what the replay is
    compared on besides, ``stopped_at_s`` (s after the first sample to the first stop of
    either kind, or ``None``), ``safety_stop`` (the rig stopped on its own: the band, a
    limit or a fault) and ``emergency_stop`` (a person pressed the emergency stop first: no
    band could have avoided it, and a replay, which has no one to press it, never predicts
    one)."""
    m = session_metrics(samples)
    stopped, pressed = _stop_time(samples)
    return {key: m[key] for key in WINDOW_KEYS} | {
        "safety_stop": stopped is not None and not pressed,
        "emergency_stop": pressed,
        "stopped_at_s": stopped,
    }


def recorded_metrics(fit: Fit) -> dict[str, Any]:
    """The compared metrics of the recording's window (from the path's start to the end)."""
    return window_metrics(fit.recording.samples)


def compare(fit: Fit, params: LawParams, recorded: dict[str, Any] | None = None) -> dict[str, Any]:
    """Replay with ``params``: the predicted metrics beside the recorded ones (the same
    window: from the path's start to the end of the session). ``recorded`` is
    :func:`recorded_metrics` when already known."""
    predicted = window_metrics(replay(fit, params))
    return {
        "recorded": recorded if recorded is not None else recorded_metrics(fit),
        "predicted": predicted,
        "fit": fit.quality(),
        "window": {"t_start": fit.recording.t_start, "duration_s": fit.recording.duration},
    }


def without_samples(fit: Fit) -> Fit:
    """``fit`` without the recorded samples (what a replay needs, for caching)."""
    empty = fit.recording.samples[:0]
    return replace(fit, recording=replace(fit.recording, samples=empty))


def what_if(samples: NDArray[np.void], exercise: Exercise, params: LawParams) -> dict[str, Any]:
    """Fit the session's patient and replay it with ``params`` (see :func:`compare`)."""
    return compare(fit_patient(samples, exercise), params)
