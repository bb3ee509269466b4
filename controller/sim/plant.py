"""The simulated rig: true 2-link dynamics with friction, actuator saturation and sensor noise.

The plant's ``θ`` differs from the controller's initial ``θ̂`` (the controller does not know
it). Friction is viscous plus Coulomb, the Coulomb part smoothed with ``tanh(q̇/v_eps)`` so
RK4 sees a continuous right-hand side. The actuators saturate at ``actuator_limit``
regardless of what the law commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.planar2 import TwoLinkParams
from controller.sim.patients import HILL_CURVATURE


@dataclass(frozen=True)
class PlantParams:
    """The true rig (SI units).

    Parameters
    ----------
    arm : TwoLinkParams
        True geometry and inertia.
    viscous : (2,) N·m·s/rad
    coulomb : (2,) N·m
    v_eps : rad/s, smoothing of the Coulomb term.
    actuator_limit : (2,) N·m, motor saturation.
    force_noise : N, standard deviation of the force-sensor noise per axis.
    velocity_noise : rad/s, standard deviation of the joint-velocity estimate noise.
    substeps : RK4 steps per control period.
    """

    arm: TwoLinkParams = field(default_factory=TwoLinkParams)
    viscous: tuple[float, float] = (0.3, 0.2)
    coulomb: tuple[float, float] = (0.4, 0.25)
    v_eps: float = 0.01
    actuator_limit: tuple[float, float] = (40.0, 25.0)
    force_noise: float = 0.3
    velocity_noise: float = 0.002
    substeps: int = 2

    def __post_init__(self) -> None:
        for name in ("viscous", "coulomb", "actuator_limit"):
            values = getattr(self, name)
            if len(values) != 2 or not all(math.isfinite(v) and v >= 0.0 for v in values):
                raise ValueError(f"{name} = {values!r} must be two finite non-negative numbers")
        if min(self.actuator_limit) <= 0.0:
            raise ValueError(f"actuator_limit = {self.actuator_limit!r} must be positive")
        for name in ("v_eps", "force_noise", "velocity_noise"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r} must be finite and non-negative")
        if self.v_eps <= 0.0:
            raise ValueError(f"v_eps = {self.v_eps!r} must be positive")
        if not (1 <= self.substeps <= 50):
            raise ValueError(f"substeps = {self.substeps!r} must lie in [1, 50]")

    @classmethod
    def ideal(cls, arm: TwoLinkParams | None = None, substeps: int = 2) -> PlantParams:
        """A plant with no friction, no noise and actuators that never saturate."""
        return cls(
            arm=arm or TwoLinkParams(),
            viscous=(0.0, 0.0),
            coulomb=(0.0, 0.0),
            actuator_limit=(1e9, 1e9),
            force_noise=0.0,
            velocity_noise=0.0,
            substeps=substeps,
        )

    def friction_model(self) -> JointFriction:
        """This rig's joint friction as a rig engineer measures it (here: exactly), for the
        law's friction feed-forward."""
        return JointFriction(self.viscous, self.coulomb, self.v_eps)

    def adaptation_deadzone(
        self, k_s: tuple[float, ...], joint_speed: float = 0.5, *, compensated: bool = False
    ) -> float:
        """The dead-zone of the adaptation (N·m) a rig engineer would set for this rig.

        ``compensated`` (the law feeds the measured friction forward): the standard deviation
        of ``‖K_s s‖`` that the joint-velocity noise alone produces, ``‖σ_v K_s‖`` — below
        it the sliding error is the sensor's, not the model's. Otherwise (the first
        version, kept for comparison) the torque that unmodelled friction and the noise
        produce, ``‖F_c + F_v ω + 3 σ_v K_s‖`` per joint at a typical exercise joint speed
        ``ω`` (rad/s), which hides most of what a wrong ``θ̂`` does. 0 for the ideal
        plant, where every sliding error carries information."""
        k = (k_s * 2)[:2] if len(k_s) == 1 else k_s
        if compensated:
            return math.hypot(self.velocity_noise * k[0], self.velocity_noise * k[1])
        d = [
            self.coulomb[j] + self.viscous[j] * joint_speed + 3.0 * self.velocity_noise * k[j]
            for j in range(2)
        ]
        return math.hypot(d[0], d[1])

    def pack(self) -> NDArray[np.float64]:
        """``[θ(5), l1, l2, gravity, Fv(2), Fc(2), v_eps, τ_max(2)]`` for the compiled loop."""
        return np.array(
            [
                *self.arm.theta(),
                self.arm.l1,
                self.arm.l2,
                self.arm.gravity,
                *self.viscous,
                *self.coulomb,
                self.v_eps,
                *self.actuator_limit,
            ],
            dtype=np.float64,
        )


@numba.njit(cache=True, inline="always")
def hand(P: NDArray[np.float64], q0: float, q1: float) -> tuple[float, float]:
    """Forward kinematics with the plant's link lengths."""
    l1, l2 = P[5], P[6]
    return l1 * math.cos(q0) + l2 * math.cos(q0 + q1), l1 * math.sin(q0) + l2 * math.sin(q0 + q1)


@numba.njit(cache=True, inline="always")
def hand_velocity(
    P: NDArray[np.float64], q0: float, q1: float, w0: float, w1: float
) -> tuple[float, float]:
    l1, l2 = P[5], P[6]
    s1, c1 = math.sin(q0), math.cos(q0)
    s12, c12 = math.sin(q0 + q1), math.cos(q0 + q1)
    return (
        (-l1 * s1 - l2 * s12) * w0 - l2 * s12 * w1,
        (l1 * c1 + l2 * c12) * w0 + l2 * c12 * w1,
    )


@numba.njit(cache=True, inline="always")
def accel(
    P: NDArray[np.float64],
    q0: float,
    q1: float,
    w0: float,
    w1: float,
    t0: float,
    t1: float,
    fx: float,
    fy: float,
) -> tuple[float, float]:
    """``q̈ = M⁻¹(τ + Jᵀ f − C q̇ − g − friction)`` of the true plant."""
    th0, th1, th2, th3, th4 = P[0], P[1], P[2], P[3], P[4]
    l1, l2, grav = P[5], P[6], P[7]
    s2, c2 = math.sin(q1), math.cos(q1)
    s1, c1 = math.sin(q0), math.cos(q0)
    s12, c12 = math.sin(q0 + q1), math.cos(q0 + q1)
    m00 = th0 + 2.0 * th2 * c2
    m01 = th1 + th2 * c2
    m11 = th1
    h = th2 * s2
    cq0 = -h * w1 * w0 - h * (w0 + w1) * w1
    cq1 = h * w0 * w0
    g0 = grav * (th3 * c1 + th4 * c12)
    g1 = grav * th4 * c12
    fr0 = P[8] * w0 + P[10] * math.tanh(w0 / P[12])
    fr1 = P[9] * w1 + P[11] * math.tanh(w1 / P[12])
    jt0 = (-l1 * s1 - l2 * s12) * fx + (l1 * c1 + l2 * c12) * fy
    jt1 = -l2 * s12 * fx + l2 * c12 * fy
    r0 = t0 + jt0 - cq0 - g0 - fr0
    r1 = t1 + jt1 - cq1 - g1 - fr1
    det = m00 * m11 - m01 * m01
    return (m11 * r0 - m01 * r1) / det, (-m01 * r0 + m00 * r1) / det


@numba.njit(cache=True, inline="always")
def true_inertia(P: NDArray[np.float64], q1: float) -> tuple[float, float, float]:
    """``M11, M12, M22`` of the true plant."""
    c2 = math.cos(q1)
    return P[0] + 2.0 * P[2] * c2, P[1] + P[2] * c2, P[1]


#: A patient drive as the compiled code takes it (``PatientDrive.compiled()``):
#: ``x_int (N,2), xd_int (N,2), k_int (N,), d_int (N,), f_ext (N,2),
#: [spastic gain, spastic threshold, Hill v_max]``.
DriveArrays = tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
]


@numba.njit(cache=True, inline="always")
def human_force(
    k: int,
    x0: float,
    x1: float,
    v0: float,
    v1: float,
    drive: DriveArrays,
) -> tuple[float, float]:
    """The patient's force (N) at step ``k`` on a hand at ``x`` moving at ``v``: the active
    part scaled by Hill's force–velocity factor, plus the spastic resistance
    (:mod:`controller.sim.patients`)."""
    pat_x, pat_xd, pat_k, pat_d, pat_f, spastic = drive
    sp_gain, sp_thr, v_max = spastic[0], spastic[1], spastic[2]
    fx = pat_k[k] * (pat_x[k, 0] - x0) + pat_d[k] * (pat_xd[k, 0] - v0) + pat_f[k, 0]
    fy = pat_k[k] * (pat_x[k, 1] - x1) + pat_d[k] * (pat_xd[k, 1] - v1) + pat_f[k, 1]
    f_norm = math.sqrt(fx * fx + fy * fy)
    if f_norm > 0.0 and v_max < math.inf:
        along = (v0 * fx + v1 * fy) / f_norm
        if along > 0.0:
            u = along / v_max
            h = 0.0 if u >= 1.0 else (1.0 - u) / (1.0 + u / HILL_CURVATURE)
            fx *= h
            fy *= h
    speed = math.sqrt(v0 * v0 + v1 * v1)
    if sp_gain > 0.0 and speed > sp_thr:
        mag = sp_gain * (speed - sp_thr) / speed
        fx -= mag * v0
        fy -= mag * v1
    return fx, fy


@numba.njit(cache=True, inline="always")
def _stage(
    P: NDArray[np.float64],
    q0: float,
    q1: float,
    w0: float,
    w1: float,
    a0: float,
    a1: float,
    k: int,
    drive: DriveArrays,
) -> tuple[float, float]:
    """``q̈`` at one RK4 stage, with the patient's force at that stage's hand state."""
    x0, x1 = hand(P, q0, q1)
    v0, v1 = hand_velocity(P, q0, q1, w0, w1)
    f0, f1 = human_force(k, x0, x1, v0, v1, drive)
    return accel(P, q0, q1, w0, w1, a0, a1, f0, f1)


@numba.njit(cache=True)
def step_period(
    P: NDArray[np.float64],
    q0: float,
    q1: float,
    w0: float,
    w1: float,
    a0: float,
    a1: float,
    dt: float,
    substeps: int,
    k: int,
    drive: DriveArrays,
) -> tuple[float, float, float, float]:
    """Integrate one control period with RK4 (``substeps`` steps), torque ``(a0, a1)`` held and
    the patient's force of step ``k`` evaluated at every stage; returns ``q, q̇``."""
    h = dt / substeps
    for _ in range(substeps):
        k1a0, k1a1 = _stage(P, q0, q1, w0, w1, a0, a1, k, drive)
        qb0, qb1 = q0 + 0.5 * h * w0, q1 + 0.5 * h * w1
        wb0, wb1 = w0 + 0.5 * h * k1a0, w1 + 0.5 * h * k1a1
        k2a0, k2a1 = _stage(P, qb0, qb1, wb0, wb1, a0, a1, k, drive)
        qc0, qc1 = q0 + 0.5 * h * wb0, q1 + 0.5 * h * wb1
        wc0, wc1 = w0 + 0.5 * h * k2a0, w1 + 0.5 * h * k2a1
        k3a0, k3a1 = _stage(P, qc0, qc1, wc0, wc1, a0, a1, k, drive)
        qe0, qe1 = q0 + h * wc0, q1 + h * wc1
        we0, we1 = w0 + h * k3a0, w1 + h * k3a1
        k4a0, k4a1 = _stage(P, qe0, qe1, we0, we1, a0, a1, k, drive)
        q0 += h / 6.0 * (w0 + 2.0 * wb0 + 2.0 * wc0 + we0)
        q1 += h / 6.0 * (w1 + 2.0 * wb1 + 2.0 * wc1 + we1)
        w0 += h / 6.0 * (k1a0 + 2.0 * k2a0 + 2.0 * k3a0 + k4a0)
        w1 += h / 6.0 * (k1a1 + 2.0 * k2a1 + 2.0 * k3a1 + k4a1)
    return q0, q1, w0, w1


#: Columns of a drive table (:func:`drive_table`): ``x_int, xd_int, k_int, d_int, f_ext``.
DRIVE_COLUMNS = 8


def drive_table(drive: DriveArrays) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A compiled drive as one C-contiguous ``(N, 8)`` table (columns ``x_int(2), xd_int(2),
    k_int, d_int, f_ext(2)``) and its ``(3,)`` spastic/Hill vector: two arrays, which
    numba's dispatcher types far faster than the six of :data:`DriveArrays`."""
    x_int, xd_int, k_int, d_int, f_ext, spastic = drive
    table = np.empty((k_int.shape[0], DRIVE_COLUMNS), dtype=np.float64)
    table[:, 0:2] = x_int
    table[:, 2:4] = xd_int
    table[:, 4] = k_int
    table[:, 5] = d_int
    table[:, 6:8] = f_ext
    return table, np.ascontiguousarray(spastic, dtype=np.float64)


@numba.njit(cache=True, inline="always")
def _table_drive(table: NDArray[np.float64], spastic: NDArray[np.float64]) -> DriveArrays:
    """A :func:`drive_table` as :data:`DriveArrays` (views of ``table``, no copy)."""
    return table[:, 0:2], table[:, 2:4], table[:, 4], table[:, 5], table[:, 6:8], spastic


@numba.njit(cache=True, inline="always")
def _force_into(P: NDArray[np.float64], y: NDArray[np.float64], k: int, drive: DriveArrays) -> None:
    """``y[4:6] =`` the :func:`human_force` (N) of drive step ``k`` at the state ``y[0:4]``."""
    x0, x1 = hand(P, y[0], y[1])
    v0, v1 = hand_velocity(P, y[0], y[1], y[2], y[3])
    y[4], y[5] = human_force(k, x0, x1, v0, v1, drive)


@numba.njit(cache=True)
def rig_force(
    P: NDArray[np.float64],
    table: NDArray[np.float64],
    spastic: NDArray[np.float64],
    y: NDArray[np.float64],
    k: int,
) -> None:
    """``y[4:6] =`` the noise-free patient force (N) of :func:`drive_table` row ``k`` at the
    state ``y[0:4] = [q rad (2), q̇ rad/s (2)]``."""
    _force_into(P, y, k, _table_drive(table, spastic))


@numba.njit(cache=True)
def rig_step(
    P: NDArray[np.float64],
    table: NDArray[np.float64],
    spastic: NDArray[np.float64],
    y: NDArray[np.float64],
    t0: float,
    t1: float,
    dt: float,
    substeps: int,
    k: int,
    k_next: int,
) -> None:
    """One write of the simulated rig in a single compiled call. ``y`` is
    ``[q(2) rad, q̇(2) rad/s, f_h(2) N]``, updated in place: the commanded torque ``(t0, t1)``
    (N·m; non-finite → 0, then saturated at ``P[13:15]``) is held for one :func:`step_period`
    with the patient's force of drive row ``k``; then, if ``k_next >= 0``, ``y[4:6]`` becomes
    the noise-free :func:`human_force` of row ``k_next`` at the new state (else it is left
    unchanged, for the caller to compute in another window). ``table, spastic`` are a
    :func:`drive_table`."""
    drive = _table_drive(table, spastic)
    if not (math.isfinite(t0) and math.isfinite(t1)):  # before min/max: they eat NaN
        t0 = 0.0
        t1 = 0.0
    a0 = min(P[13], max(-P[13], t0))
    a1 = min(P[14], max(-P[14], t1))
    q0, q1, w0, w1 = step_period(P, y[0], y[1], y[2], y[3], a0, a1, dt, substeps, k, drive)
    y[0], y[1], y[2], y[3] = q0, q1, w0, w1
    if k_next >= 0:
        _force_into(P, y, k_next, drive)
