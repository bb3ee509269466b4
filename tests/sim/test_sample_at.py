"""The scalar one-time path (``Trajectory.sample_at``, used by the control loop) equals the
vectorised ``Trajectory.sample`` (used by the simulator and the plots)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.paths.trajectories import TRAJECTORIES, Circle, Trajectory, TrajectoryError
from tests.sim.test_trajectories import CASES, _ids, _random_trajectory

#: Tolerance: the two paths use the same formulas; numpy's and libm's sin/cos (and the
#: ellipse's matrix product) may differ in the last bits.
ATOL = 1e-12


def _vectorised(traj: Trajectory, t: float) -> list[float]:
    s = traj.sample(np.array([t]))
    return [*s.x[0], *s.xd[0], *s.xdd[0]]


@settings(max_examples=300, deadline=None)
@given(traj=_random_trajectory(), frac=st.floats(0.0, 1.0), laps=st.integers(0, 50))
def test_sample_at_equals_sample(traj: Trajectory, frac: float, laps: int) -> None:
    for t in (frac * traj.ramp, traj.ramp + frac * traj.period, laps * traj.period * (1 + frac)):
        scalar = traj.sample_at(t)
        assert all(isinstance(v, float) for v in scalar)
        np.testing.assert_allclose(scalar, _vectorised(traj, t), rtol=1e-12, atol=ATOL)
        phase = traj.phase(np.array([t]))
        np.testing.assert_allclose(
            traj.phase_at(t), [float(p[0]) for p in phase], rtol=1e-13, atol=ATOL
        )


def test_every_kind_is_covered() -> None:
    assert {type(c).name for c in CASES} == set(TRAJECTORIES)


@pytest.mark.parametrize("traj", CASES, ids=_ids(CASES))
def test_sample_at_on_the_grid(traj: Trajectory) -> None:
    times = np.concatenate([[0.0, traj.ramp], np.linspace(0.0, traj.ramp + 2 * traj.period, 501)])
    vec = traj.sample(times)
    scalar = np.array([traj.sample_at(float(t)) for t in times])
    np.testing.assert_allclose(scalar[:, 0:2], vec.x, rtol=0.0, atol=ATOL)
    np.testing.assert_allclose(scalar[:, 2:4], vec.xd, rtol=0.0, atol=ATOL)
    np.testing.assert_allclose(scalar[:, 4:6], vec.xdd, rtol=0.0, atol=1e-10)


@pytest.mark.parametrize("t", [-1e-9, math.nan, math.inf, -math.inf])
def test_sample_at_refuses_bad_times(t: float) -> None:
    with pytest.raises(TrajectoryError):
        Circle().sample_at(t)
    with pytest.raises(TrajectoryError):
        Circle().sample(np.array([t]))


@dataclass(frozen=True)
class _Spiral(Trajectory):
    """A path with no scalar formula of its own: ``sample_at`` falls back to ``path``."""

    name: ClassVar[str] = "test-only"
    period: float = 3.0
    ramp: float = 0.5

    def path(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = np.stack([np.cos(phi) * 0.1, 0.4 + 0.05 * np.sin(3 * phi)], axis=-1)
        dp = np.stack([-np.sin(phi) * 0.1, 0.15 * np.cos(3 * phi)], axis=-1)
        ddp = np.stack([-np.cos(phi) * 0.1, -0.45 * np.sin(3 * phi)], axis=-1)
        return p, dp, ddp


@settings(max_examples=50, deadline=None)
@given(t=st.floats(0.0, 100.0))
def test_fallback_path_at(t: float) -> None:
    traj = _Spiral()
    np.testing.assert_allclose(traj.sample_at(t), _vectorised(traj, t), rtol=1e-12, atol=ATOL)
