"""The smooth force cap: ``k_c = G·F·φ(k_p ρ/F)/ρ`` (C³ in ``ρ``), its bounds, its exact
derivative, its potential, the compiled path, and the torque a patient feels in closed loop
when the hand crosses the cap radius (the hard ``min`` stepped there)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm.planar2 import TwoLinkParams
from controller.law import LawParams, applied_stiffness, potential, stiffness
from controller.law import fast2dof as F
from controller.law.presets import SIM_DEFAULT
from controller.law.stiffness import (
    CAP_BAND,
    applied_stiffness_z,
    cap_band_radii,
    cap_smooth,
    stiffness_z,
)
from controller.paths.trajectories import Circle, TrajectorySample
from controller.sim import patients as pt
from controller.sim import scenarios
from controller.sim.loop import COL
from controller.sim.patients import FloatArray, PatientDrive, _no_intent
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM, simulate

STIFF = SIM_DEFAULT.replace(k1=30000.0)

capped_params = st.builds(
    LawParams,
    a_h=st.floats(0.0, 0.05),
    a=st.floats(300.0, 3000.0),
    k1=st.one_of(st.just(30000.0), st.floats(2000.0, 30000.0)),
    p=st.floats(1e-4, 1e-2),
    h_t=st.floats(0.005, 0.05),
    force_limit=st.floats(20.0, 120.0),
).filter(lambda p: p._derived.cap is not None)


def _force(r: float, params: LawParams, band: float = CAP_BAND) -> float:
    return float(applied_stiffness(r, params, band)) * r


def test_hand_worked_values_at_the_cap_points() -> None:
    """At ``k_p ρ = F``: ``t = ½``, ``I(½) = 5/64``, ``φ(1) = 1 − 2δ·5/64``; at the band's
    lower edge the spring is the paper's, past its upper edge exactly ``F``."""
    rho1, rho2 = STIFF._derived.cap
    for rho in (rho1, rho2):
        assert _force(rho, STIFF) == pytest.approx(80.0 * (1.0 - 2.0 * CAP_BAND * 5.0 / 64.0))
        assert _force(rho, STIFF, 0.0) == pytest.approx(80.0)  # the hard min
    lo1, hi1, hi2, lo2 = cap_band_radii(STIFF)
    assert float(stiffness(lo1, STIFF)) * lo1 == pytest.approx(80.0 * (1.0 - CAP_BAND))
    assert float(stiffness(hi1, STIFF)) * hi1 == pytest.approx(80.0 * (1.0 + CAP_BAND))
    assert float(stiffness(hi2, STIFF)) * hi2 == pytest.approx(80.0 * (1.0 + CAP_BAND))
    assert float(stiffness(lo2, STIFF)) * lo2 == pytest.approx(80.0 * (1.0 - CAP_BAND))
    r = 0.999 * lo1
    assert float(applied_stiffness(r, STIFF)) == float(stiffness(r, STIFF))
    for r in (1.001 * hi1, 0.5 * (hi1 + hi2), 0.999 * hi2):
        assert _force(r, STIFF) == pytest.approx(80.0, rel=1e-14)
    # The plateau adds exactly F per metre to the potential.
    a, b = 1.01 * hi1, 0.99 * hi2
    assert float(potential(b, STIFF)) - float(potential(a, STIFF)) == pytest.approx(
        80.0 * (b - a), rel=1e-12
    )
    # The paper's defaults stay below the band: nothing changes for the stage presets.
    assert cap_band_radii(SIM_DEFAULT) == ()


@given(capped_params, st.floats(1e-4, 0.3))
def test_force_never_exceeds_the_limit_nor_the_paper_spring(params: LawParams, r: float) -> None:
    k_c = float(applied_stiffness(r, params))
    assert k_c * r <= params.force_limit * (1.0 + 1e-12)
    assert k_c <= float(stiffness(r, params)) * (1.0 + 1e-12)
    assert k_c >= 0.0


def _band_point(params: LawParams, where: float) -> float:
    """A radius (m) inside the outer edges of the cap band, ``where ∈ [0, 1]``."""
    edges = cap_band_radii(params)
    return edges[0] + where * (edges[-1] - edges[0])


@settings(max_examples=200)
@given(capped_params, st.floats(0.0, 1.0))
def test_derivative_is_exact_across_the_band(params: LawParams, where: float) -> None:
    """``dk_c/dz`` against a central difference of ``k_c`` (C³: the error is O(h²))."""
    z = _band_point(params, where) ** 2
    k, dk = applied_stiffness_z(z, params)
    h = 1e-6 * z
    numeric = (applied_stiffness_z(z + h, params)[0] - applied_stiffness_z(z - h, params)[0]) / (
        2 * h
    )
    assert dk == pytest.approx(numeric, rel=1e-5, abs=1e-9 * k / z)


def _dk_jump(params: LawParams, rho: float, band: float, rel: float) -> float:
    """``|dk_c/dz(ρ² + h) − dk_c/dz(ρ² − h)|``, ``h = rel·ρ²``, in N/m³."""
    z = rho * rho
    plus = applied_stiffness_z(z * (1 + rel), params, band)[1]
    minus = applied_stiffness_z(z * (1 - rel), params, band)[1]
    return abs(plus - minus)


@settings(max_examples=200)
@given(capped_params)
def test_derivative_is_continuous_at_the_cap_points_and_band_edges(params: LawParams) -> None:
    """The jump of ``dk_c/dz`` over ``ρ² ± h`` shrinks like ``h`` (C¹); the hard ``min``
    jumps by ``|dk_p/dz + F/(2ρ³)|`` whatever ``h`` — the same check fails for it."""
    rho1, rho2 = params._derived.cap
    for rho in (rho1, rho2, *cap_band_radii(params)):
        if rho >= params._derived.a_r:  # the cut-off blend is C² on its own (test_profiles)
            continue
        k_p, dk_p = stiffness_z(rho * rho, params)
        scale = abs(dk_p) + k_p / (rho * rho)
        for rel in (1e-6, 1e-8):
            assert _dk_jump(params, rho, CAP_BAND, rel) <= 1e3 * rel * scale + 1e-9 * scale
        if rho in (rho1, rho2):
            kink = abs(dk_p + k_p / (2 * rho * rho))  # 0 only if the peak force is F
            old = _dk_jump(params, rho, 0.0, 1e-8)
            assert old == pytest.approx(kink, rel=1e-3, abs=1e-6 * scale)
            if kink > 1e-3 * scale:
                assert old > 1e3 * 1e-8 * scale + 1e-9 * scale  # the bound catches the min


@settings(max_examples=100)
@given(capped_params, st.floats(0.0, 1.0))
def test_potential_gradient_is_the_force_in_the_band(params: LawParams, where: float) -> None:
    r = _band_point(params, where)
    h = 1e-7 * r
    numeric = (float(potential(r + h, params)) - float(potential(r - h, params))) / (2 * h)
    assert numeric == pytest.approx(_force(r, params), rel=1e-6, abs=1e-9 * params.force_limit)


@settings(max_examples=10, deadline=None)
@given(capped_params)
def test_potential_equals_a_fine_quadrature(params: LawParams) -> None:
    """``P_c`` at the far end of the band against a 4 000-panel Simpson rule of ``k_c ρ``."""
    end = cap_band_radii(params)[-1]
    grid = np.linspace(0.0, end, 4001)
    f = np.array([_force(float(x), params) if x > 0 else 0.0 for x in grid])
    step = grid[1] - grid[0]
    simpson = step / 3.0 * (f[0] + f[-1] + 4.0 * f[1:-1:2].sum() + 2.0 * f[2:-1:2].sum())
    assert float(potential(end, params)) == pytest.approx(simpson, rel=1e-7)


def test_cap_smooth_is_the_hard_min_for_a_zero_band() -> None:
    for z, k in ((1e-4, 1e4), (1e-4, 5e3), (4e-4, 1e4)):
        rho = math.sqrt(z)
        assert cap_smooth(k, 1.0, z, 80.0, 0.0)[0] == min(k, 80.0 / rho)


@settings(max_examples=100)
@given(capped_params, st.floats(0.0, 1.0), st.sampled_from([0.0, 0.25, CAP_BAND]))
def test_compiled_stiffness_equals_the_python_law(
    params: LawParams, where: float, band: float
) -> None:
    packed = F.pack(params, TwoLinkParams(), cap_band=band)
    for r in (_band_point(params, where), 0.999 * cap_band_radii(params)[0]):
        fast = F._applied_stiffness(r * r, packed)
        slow = applied_stiffness_z(r * r, params, band)
        assert fast == pytest.approx(slow, rel=1e-12, abs=1e-12)


# ------------------------------------------------------------------ closed loop


@dataclass(frozen=True)
class SlowPush(pt.PatientModel):
    """A push in a fixed world direction (degrees) that rises linearly to ``peak`` (N) over
    ``rise`` s from ``start``, is held for ``hold`` s and falls back over ``fall`` s."""

    name: ClassVar[str] = "slow-push"

    peak: float = 220.0
    angle: float = 160.0
    start: float = 1.0
    rise: float = 4.0
    hold: float = 0.5
    fall: float = 4.0

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        u = np.array([math.cos(math.radians(self.angle)), math.sin(math.radians(self.angle))])
        up = np.clip((t - self.start) / self.rise, 0.0, 1.0)
        down = np.clip((t - self.start - self.rise - self.hold) / self.fall, 0.0, 1.0)
        return _no_intent(desired, f_ext=(self.peak * (up - down))[:, None] * u)


#: The bound on the law's torque rate the probe asserts: the runtime's own worst-case fade
#: into a stop (docs/control-law.md), 3 N·m per tick at 1 kHz.
TORQUE_RATE_BOUND = 3000.0  # N·m/s


def _probe(monkeypatch: pytest.MonkeyPatch, band: float, dt: float) -> tuple[float, float]:
    """Largest per-tick torque change (N·m) and the hand's inward speed (m/s) when it
    crosses back through ``ρ1``, on the realistic plant (friction, 40/25 N·m actuators;
    sensor noise off: it alone moves the torque by up to 0.8 N·m per tick)."""
    monkeypatch.setattr(scenarios, "pack", functools.partial(F.pack, cap_band=band))
    plant = PlantParams(arm=TRUE_ARM, force_noise=0.0, velocity_noise=0.0)
    path = Circle(center=(0.0, 0.2), radius=0.01, period=20.0)  # near the shoulder, see doc
    res = simulate(STIFF, path, SlowPush(), duration=11.5, plant=plant, dt=dt, friction=None)
    assert res.stop_reason == "none"
    log = res.log
    r = log[:, COL["r"]]
    rho1 = STIFF._derived.cap[0]
    crossings = np.flatnonzero(np.diff(np.sign(r - rho1)) != 0)
    assert len(crossings) == 2  # out, slowly, while pushing; back in when the push eases
    back = int(crossings[1])
    speed = (r[back] - r[back + 1]) / dt
    # The actuators are not saturated around the return, so the law's torque is applied.
    window = slice(back - int(0.005 / dt), back + int(0.05 / dt))
    assert not log[window, COL["asat"]].any()
    tau = log[:, [COL["tau0"], COL["tau1"]]]
    steps = np.max(np.abs(np.diff(tau, axis=0)), axis=1)
    return float(steps.max()), float(speed)


def test_crossing_the_cap_radius_in_closed_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """k1 = 30 000: the patient pushes outward slowly past ``ρ1``, then eases off and the
    law pulls the hand back through ``ρ1`` at ~0.2 m/s. The hard ``min`` steps the torque
    by ~59 N·m in one tick at 1 kHz and by as much at 2 kHz (a step, not a rate); the smooth
    cap changes it at a bounded rate, so its largest per-tick change halves with the tick."""
    result = {}
    for band in (0.0, CAP_BAND):
        for dt in (1e-3, 5e-4):
            result[band, dt] = _probe(monkeypatch, band, dt)
            print(
                f"band {band}, dt {dt * 1e3:.1f} ms: largest per-tick torque change "
                f"{result[band, dt][0]:.2f} N·m (hand back through ρ1 at "
                f"{result[band, dt][1]:.2f} m/s)"
            )
    for dt in (1e-3, 5e-4):
        step, speed = result[CAP_BAND, dt]
        assert speed > 0.1
        assert step <= TORQUE_RATE_BOUND * dt
        # The hard min violates the same bound: this test can fail.
        assert result[0.0, dt][0] > 5.0 * TORQUE_RATE_BOUND * dt
    assert result[CAP_BAND, 5e-4][0] < 0.6 * result[CAP_BAND, 1e-3][0]
    assert result[0.0, 5e-4][0] > 0.9 * result[0.0, 1e-3][0]
