"""Hours on a realistic rig: the adaptive estimate stays bounded and plausible.

A passive patient, ``a_h = 0`` (paper test i), friction and sensor noise, for 30 minutes and
for an hour. The default law feeds the rig's measured friction forward and adapts outside
the noise-sized dead-zone (:meth:`PlantParams.adaptation_deadzone`): no entry leaves the
plausible set or changes sign, the last ten minutes drift by under 5 % of each true value,
the estimate ends nearer the truth than it started, and the tracking is better than the
first version's. The 1-hour test prints the ``θ̂`` trajectory (``pytest -s``).

For comparison, with the friction left unmodelled (``friction=None``, as the first
version): the plain update drifts without bound (``θ̂₂`` changes sign within ten minutes);
the projection alone (no dead-zone) keeps every entry in the set and of the right sign, but
friction walks the estimate to the faces of the box.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.law.projection import ParameterSet
from controller.sim import loop as L
from controller.sim.scenarios import NOMINAL_ARM, TRUE_ARM, SimResult, run_scenario

EVERY = 100  # one log row per 0.1 s


def _run(
    minutes: float, pset: ParameterSet | None = None, *, compensated: bool = True
) -> SimResult:
    return run_scenario(
        "assistive",
        duration=minutes * 60.0,
        parameter_set=pset,
        log_every=EVERY,
        friction="plant" if compensated else None,
    )


def _rms_error(result: SimResult, start_s: float) -> float:
    t, r = result.log[:, L.C_T], result.log[:, L.C_R]
    return float(np.sqrt(np.mean(r[t >= start_s] ** 2)))


def _bounded(result: SimResult) -> np.ndarray:
    assert result.stop_reason == "none"
    theta = result.log[:, L.C_TH : L.C_TH + 5]
    pset = NOMINAL_ARM.plausible_set()
    assert all(pset.contains(row) for row in theta)
    assert np.all(np.sign(theta) == np.sign(TRUE_ARM.theta()))
    return theta


def _check(result: SimResult, plain: SimResult, minutes: float) -> np.ndarray:
    theta = _bounded(result)
    true = TRUE_ARM.theta()
    last = result.log[:, L.C_T] >= (minutes - 10.0) * 60.0
    drift = np.ptp(theta[last], axis=0) / np.abs(true)
    assert np.all(drift < 0.05), drift
    # Nearer the truth than it started (the inertial entries, in the metric of L⁻¹).
    start, end = theta[0, :3] - true[:3], theta[-1, :3] - true[:3]
    assert float(end @ end) < float(start @ start)
    assert _rms_error(result, 60.0) <= _rms_error(plain, 60.0) * 0.5
    return theta


@pytest.mark.slow
def test_thirty_minutes_bounded_estimates() -> None:
    plain = _run(30.0, ParameterSet.unbounded(5), compensated=False)
    # The plain update is what the audit saw: θ̂₂ changes sign.
    assert np.any(np.sign(plain.log[:, L.C_TH + 2]) != np.sign(TRUE_ARM.theta()[2]))
    _check(_run(30.0), plain, 30.0)
    _bounded(_run(30.0, NOMINAL_ARM.plausible_set(deadzone=0.0), compensated=False))


@pytest.mark.slow
def test_one_hour_bounded_estimates() -> None:
    plain = _run(60.0, ParameterSet.unbounded(5), compensated=False)
    result = _run(60.0)
    theta = _check(result, plain, 60.0)
    alone = _bounded(_run(60.0, NOMINAL_ARM.plausible_set(deadzone=0.0), compensated=False))
    rows = {m: min(len(theta) - 1, round(m * 60.0 / result.dt)) for m in (0, 10, 30, 60)}
    true = TRUE_ARM.theta()
    print("\nθ̂ over one hour, passive patient, a_h = 0, realistic plant (default law)")
    print(f"  true        {np.array2string(true, precision=4)}")
    for m, i in rows.items():
        print(
            f"  {m:2d} min proj {np.array2string(theta[i], precision=4)}"
            f"   projection alone (unmodelled friction) {np.array2string(alone[i], precision=4)}"
            f"   plain {np.array2string(plain.log[i, L.C_TH : L.C_TH + 5], precision=4)}"
        )
    print(
        f"  RMS error after 1 min: default {_rms_error(result, 60.0) * 1e3:.2f} mm, "
        f"plain (unmodelled friction) {_rms_error(plain, 60.0) * 1e3:.2f} mm"
    )
