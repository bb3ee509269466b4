"""Figures of merit of a simulated run, computed from its log alone: those a stored session
has too (time per region, errors) by the one analytics layer
(:func:`controller.analysis.metrics.session_metrics`, over the run as telemetry samples),
the simulator's own (``V``, sectors, saturations, the stop) from the log."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.analysis.metrics import session_metrics
from controller.law import Region, Sector, potential
from controller.law.regions import radii
from controller.sim import loop as L
from controller.sim.plant import PlantParams
from controller.sim.scenarios import SimResult
from controller.sim.telemetry import samples_from_sim


def lyapunov_series(result: SimResult) -> NDArray[np.float64]:
    """``V`` (J) per sample with the true inertia and ``θ``, and ``s`` from the true velocity.

    ``q̇_r`` depends on ``(q, t)`` only, so the true ``s = q̇ − q̇_r`` follows from the logged
    ``q̇_r`` even when the controller saw a noisy ``q̇``.
    """
    log = result.log
    plant: PlantParams = result.plant
    theta = plant.arm.theta()
    c2 = np.cos(log[:, L.C_Q + 1])
    m00 = theta[0] + 2.0 * theta[2] * c2
    m01 = theta[1] + theta[2] * c2
    m11 = theta[1]
    s0 = log[:, L.C_QD] - log[:, L.C_QR]
    s1 = log[:, L.C_QD + 1] - log[:, L.C_QR + 1]
    kinetic = 0.5 * (m00 * s0 * s0 + 2.0 * m01 * s0 * s1 + m11 * s1 * s1)
    rho = np.hypot(log[:, L.C_DL], log[:, L.C_DL + 1])
    pot = np.asarray(potential(rho, result.params), dtype=float)
    gains = np.asarray(result.params.adaptation_for(5))
    err = theta[None, :] - log[:, L.C_TH : L.C_TH + 5]
    safe = np.where(gains > 0.0, gains, 1.0)
    adaptive = 0.5 * np.sum(np.where(gains > 0.0, err * err / safe, 0.0), axis=1)
    out: NDArray[np.float64] = kinetic + pot + adaptive
    return out


def path_distance(result: SimResult) -> NDArray[np.float64]:
    """Distance (m) from the hand to the nearest point of the whole path, per sample."""
    traj = result.trajectory
    t_dense = traj.ramp + np.linspace(0.0, traj.period, 2000, endpoint=False)
    dense = traj.sample(t_dense).x
    x = result.log[:, L.C_X : L.C_X + 2]
    out = np.empty(x.shape[0])
    for start in range(0, x.shape[0], 4096):
        chunk = x[start : start + 4096]
        d = np.linalg.norm(chunk[:, None, :] - dense[None, :, :], axis=2)
        out[start : start + 4096] = d.min(axis=1)
    return out


def metrics(result: SimResult) -> dict[str, Any]:
    """JSON-ready summary: time per region, errors, forces, sectors, final state, guard
    count, saturation counts, the stop, and the largest ``V̇`` seen with ``f_h = 0``."""
    log = result.log
    n = log.shape[0]
    region = log[:, L.C_REGION].astype(int)
    sector = log[:, L.C_SECTOR].astype(int)
    fh = np.hypot(log[:, L.C_FH], log[:, L.C_FH + 1])
    restoring = log[:, L.C_KAPPA] * np.hypot(log[:, L.C_DL], log[:, L.C_DL + 1])
    speed = np.hypot(log[:, L.C_XD], log[:, L.C_XD + 1])
    pushing = fh > 0.5
    sectors = {
        s.value: float(np.mean(sector[pushing] == s.code)) if np.any(pushing) else 0.0
        for s in Sector
    }
    v = lyapunov_series(result)
    vdot = np.diff(v) / result.dt
    free = result.patient_force_zero[:-1] & result.patient_force_zero[1:]
    stopped = log[:, L.C_STOPPED] != 0
    stop_index = int(np.argmax(stopped)) if np.any(stopped) else None
    r = radii(result.params)
    shared = session_metrics(samples_from_sim(result))
    return {
        "scenario": result.scenario,
        "duration_s": n * result.dt,
        "radii_m": r.as_dict(),
        "time_fraction": shared["time_fraction"],
        "rms_error_m": shared["rms_error_m"],
        "max_error_m": shared["max_error_m"],
        "rms_path_distance_m": float(np.sqrt(np.mean(path_distance(result) ** 2))),
        "max_human_force_N": float(np.max(fh)),
        "max_restoring_force_N": float(np.max(restoring)),
        "max_torque_Nm": float(np.max(np.abs(log[:, L.C_TAU : L.C_TAU + 2]))),
        "sector_fraction": sectors,
        "final_region": Region.from_code(int(region[-1])).value,
        "final_speed_m_s": float(speed[-1]),
        "max_speed_m_s": float(np.max(speed)),
        "guard_count": int(np.sum(log[:, L.C_GUARD] != 0)),
        "torque_saturated_samples": int(np.sum(log[:, L.C_TSAT] != 0)),
        "actuator_saturated_samples": int(np.sum(log[:, L.C_ASAT] != 0)),
        "force_saturated_samples": int(np.sum(log[:, L.C_FSAT] != 0)),
        "stop_reason": result.stop_reason,
        "stop_time_s": None if stop_index is None else stop_index * result.dt,
        "max_vdot_free_W": float(np.max(vdot[free])) if np.any(free) else None,
        "final_restoring_force_N": float(restoring[-1]),
    }
