"""A picture of a simulated run: the path with its region bands, and the error over time."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from controller.law import REGION_COLOURS, REGION_NAMES, radii
from controller.sim import loop as L
from controller.sim.scenarios import SimResult

_BANDS = (("a_h", "#4caf50", "H-DR"), ("a_r", "#ffb300", "R-DR"), ("a_t", "#e53935", "TS-SR"))


def _distance_to_path(
    gx: NDArray[np.float64], gy: NDArray[np.float64], path: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Distance (m) from every grid point to the nearest of the dense path samples."""
    points = np.column_stack([gx.ravel(), gy.ravel()])
    best = np.full(points.shape[0], np.inf)
    for chunk in np.array_split(path, max(1, path.shape[0] // 100)):
        d = np.linalg.norm(points[:, None, :] - chunk[None, :, :], axis=2).min(axis=1)
        best = np.minimum(best, d)
    return best.reshape(gx.shape)


def plot_run(result: SimResult, path: str | Path) -> Path:
    """Write a PNG: left, the desired path with the H-DR, R-DR and TS-SR bands and the hand's
    trace coloured by region; right, ``‖Δx‖`` over time against the region radii."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    traj = result.trajectory
    t_dense = traj.ramp + np.linspace(0.0, traj.period, 1200)
    sample = traj.sample(t_dense)
    r = radii(result.params).as_dict()
    log = result.log
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1, 1.3]})
    pad = r["a_t"] + 0.02
    xs = np.concatenate([sample.x[:, 0], log[:, L.C_X]])
    ys = np.concatenate([sample.x[:, 1], log[:, L.C_X + 1]])
    gx, gy = np.meshgrid(
        np.linspace(xs.min() - pad, xs.max() + pad, 220),
        np.linspace(ys.min() - pad, ys.max() + pad, 220),
    )
    dist = _distance_to_path(gx, gy, sample.x)
    levels = [0.0] + [r[key] for key, _, _ in _BANDS if r[key] > 0.0]
    fills = [colour for key, colour, _ in _BANDS if r[key] > 0.0]
    ax.contourf(gx, gy, dist, levels=levels, colors=fills, alpha=0.22)
    ax.contour(gx, gy, dist, levels=levels[1:], colors=fills, linewidths=0.7)
    for key, colour, label in _BANDS:
        if r[key] > 0.0:
            ax.fill([], [], color=colour, alpha=0.3, label=f"{label}: ≤ {r[key] * 100:.1f} cm")
    ax.plot(sample.x[:, 0], sample.x[:, 1], "k--", lw=1.0, label="desired path")
    region = log[:, L.C_REGION]
    colours = np.array(REGION_COLOURS)
    step = max(1, log.shape[0] // 4000)
    ax.scatter(
        log[::step, L.C_X], log[::step, L.C_X + 1], s=2, c=colours[region[::step].astype(int)]
    )
    for code, name in enumerate(REGION_NAMES):
        ax.scatter([], [], s=8, color=colours[code], label=f"hand in {name}")
    ax.text(
        0.01,
        0.01,
        "bands: distance to the path; hand colour: distance to the moving desired point",
        transform=ax.transAxes,
        fontsize=6,
    )
    ax.plot(log[-1, L.C_X], log[-1, L.C_X + 1], "ko", ms=5, label="final position")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{result.scenario}: path and regions")
    ax.legend(loc="upper right", fontsize=7)
    t = log[:, L.C_T]
    ax2.plot(t, log[:, L.C_R] * 100, "k", lw=0.8, label="‖Δx‖")
    for key, colour, label in _BANDS:
        ax2.axhline(r[key] * 100, color=colour, lw=1.0, ls="--", label=f"{key} ({label})")
    stopped = np.flatnonzero(log[:, L.C_STOPPED] != 0)
    if stopped.size:
        ax2.axvline(t[stopped[0]], color="#6a1b9a", lw=1.0, label=f"stop: {result.stop_reason}")
    ax2.set_xlabel("time (s)")
    ax2.set_ylabel("error to the desired point (cm)")
    ax2.set_title("position error and region radii")
    ax2.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target
