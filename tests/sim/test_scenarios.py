"""Simulated runs: the paper's three tests, safety limits, passivity along motion, and the
compiled loop against a plain-Python reference built from the general law."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from controller.arm import TwoLinkArm
from controller.law import Desired, LawState, ParameterError, Region, control_step, radii
from controller.law.presets import SIM_DEFAULT
from controller.paths.trajectories import Circle, TrajectoryError
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.metrics import lyapunov_series, metrics
from controller.sim.plant import PlantParams
from controller.sim.scenarios import NOMINAL_ARM, SCENARIOS, TRUE_ARM, run_scenario, simulate


def test_assistive_tracking_error_is_a_few_centimetres() -> None:
    m = metrics(run_scenario("assistive"))
    assert m["rms_error_m"] < 0.03
    assert m["max_error_m"] < 0.05
    assert m["time_fraction"]["SS-SR"] == 0.0
    assert m["stop_reason"] == "none"


def test_spike_ends_at_rest_in_the_safety_stop_with_nothing_pulling() -> None:
    result = run_scenario("spike")
    m = metrics(result)
    assert m["final_region"] == Region.SSSR.value
    assert m["stop_reason"] == "entered SS-SR"
    assert m["final_speed_m_s"] < 1e-3
    log = result.log
    after = log[:, L.C_STOPPED] != 0
    # Once stopped: no restoring force, the exercise clock and the desired point frozen.
    assert np.all(log[after, L.C_KAPPA] == 0.0)
    assert np.ptp(log[after, L.C_TAUE]) == 0.0
    assert np.ptp(log[after, L.C_XS]) == 0.0
    # The last second: the hand does not drift anywhere.
    last = log[-1000:, L.C_X : L.C_X + 2]
    assert np.max(np.linalg.norm(last - last[-1], axis=1)) < 1e-3


def test_spike_reaches_the_safety_stop_only_through_actuator_limits() -> None:
    """Errata §6: in an ideal plant the interaction controller cancels the spike."""
    ideal = metrics(
        run_scenario(
            "spike", force_limit=300.0, torque_limit=(500.0,), plant=PlantParams.ideal(TRUE_ARM)
        )
    )
    real = metrics(run_scenario("spike", force_limit=300.0, torque_limit=(500.0,)))
    assert ideal["time_fraction"]["SS-SR"] == 0.0
    assert real["final_region"] == Region.SSSR.value


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_limits_and_sector_logic_hold_in_every_scenario(name: str) -> None:
    result = run_scenario(name, duration=6.0)
    log, params = result.log, result.params
    limits = np.asarray(params.gains_for(2)[1])
    assert np.all(
        np.abs(log[:, L.C_TAU : L.C_TAU + 2]) <= np.minimum(limits, result.plant.actuator_limit)
    )
    restoring = log[:, L.C_KAPPA] * np.hypot(log[:, L.C_DL], log[:, L.C_DL + 1])
    assert np.all(restoring <= params.force_limit * (1 + 1e-12))
    power = np.sum(log[:, L.C_SX : L.C_SX + 2] * log[:, L.C_FA : L.C_FA + 2], axis=1)
    assert np.all(power <= 1e-9)
    assert np.all(np.isfinite(log))


OFFSETS: dict[str, tuple[Any, tuple[float, float]]] = {
    "H-DR at rest": ((0.01, 0.0), (0.0, 0.0)),
    "R-DR at rest": ((0.05, 0.0), (0.0, 0.0)),
    "R-DR moving": ((0.06, 0.02), (0.3, -0.2)),
    "TS-SR at rest": ("tssr", (0.0, 0.0)),
    "TS-SR moving in": ("tssr", (-0.3, 0.0)),
    "TS-SR moving across": ("tssr-y", (0.2, 0.1)),
    "SS-SR at rest": ((0.12, 0.0), (0.0, 0.0)),
    "SS-SR moving": ((0.12, 0.0), (0.2, 0.2)),
}


@pytest.mark.parametrize("case", sorted(OFFSETS))
def test_lyapunov_function_never_grows_without_human_force(case: str) -> None:
    """``V̇ ≤ 0`` along simulated motion with ``f_h = 0`` in an ideal plant (errata §5)."""
    params = SIM_DEFAULT.replace(a_h=0.03)
    rad = radii(params)
    offset, velocity = OFFSETS[case]
    if offset == "tssr":
        offset = (rad.a_r + 0.4 * params.h_t, 0.0)
    elif offset == "tssr-y":
        offset = (0.0, rad.a_r + 0.2 * params.h_t)
    result = simulate(
        params,
        Circle(ramp=1.0),
        pt.Passive(),
        duration=3.0,
        dt=1e-4,
        plant=PlantParams.ideal(TRUE_ARM, substeps=1),
        start_offset=offset,
        start_velocity=velocity,
    )
    v = lyapunov_series(result)
    vdot = np.diff(v) / result.dt
    assert np.max(vdot) <= 1e-6
    assert v[-1] <= v[0] + 1e-9
    region = int(result.log[0, L.C_REGION])
    expected = {"H-DR": 0, "R-DR": 1, "TS-SR": 2, "SS-SR": 3}[case.split()[0]]
    assert region == expected


def test_compiled_loop_matches_a_python_reference() -> None:
    """Law (general path) + true arm dynamics integrated with RK4 in plain Python, against the
    compiled loop, ideal plant, a pushing patient, 0.4 s."""
    params = SIM_DEFAULT.replace(a_h=0.02)
    dt, n = 1e-3, 400
    traj = Circle(ramp=0.5)
    patient = pt.Push(direction="perpendicular", magnitude=6.0, start=0.0)
    plant = PlantParams.ideal(TRUE_ARM, substeps=1)
    result = simulate(params, traj, patient, duration=n * dt, dt=dt, plant=plant)
    model, true = TwoLinkArm(NOMINAL_ARM), TwoLinkArm(TRUE_ARM)
    t = np.arange(n) * dt
    desired = traj.sample(t)
    drive = patient.drive(t, desired, np.random.default_rng(0))
    q = true.ik(desired.x[0])
    qd = np.zeros(2)
    state = LawState(model.theta())
    for k in range(n):
        row = result.log[k]
        assert np.allclose(row[L.C_Q : L.C_Q + 2], q, atol=1e-9)
        assert np.allclose(row[L.C_QD : L.C_QD + 2], qd, atol=1e-8)
        f_h = drive.force(k, true.fk(q), true.jacobian(q) @ qd)
        tau_e = row[L.C_TAUE]
        d = traj.sample(np.array([tau_e]))
        step = control_step(
            params, model, q, qd, f_h, Desired(d.x[0], d.xd[0], d.xdd[0]), state, dt
        )
        assert np.allclose(row[L.C_TAU : L.C_TAU + 2], step.tau, atol=1e-6)
        state = step.state

        def f(qq: np.ndarray, ww: np.ndarray, k: int = k, tau: np.ndarray = step.tau) -> np.ndarray:
            force = drive.force(k, true.fk(qq), true.jacobian(qq) @ ww)
            return true.forward_dynamics(qq, ww, tau + true.jacobian(qq).T @ force)

        k1q, k1w = qd, f(q, qd)
        k2q, k2w = qd + 0.5 * dt * k1w, f(q + 0.5 * dt * k1q, qd + 0.5 * dt * k1w)
        k3q, k3w = qd + 0.5 * dt * k2w, f(q + 0.5 * dt * k2q, qd + 0.5 * dt * k2w)
        k4q, k4w = qd + dt * k3w, f(q + dt * k3q, qd + dt * k3w)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1w + 2 * k2w + 2 * k3w + k4w)


def test_friction_and_noise_are_in_the_plant() -> None:
    ideal = metrics(run_scenario("passive", duration=8.0, plant=PlantParams.ideal(TRUE_ARM)))
    real = metrics(run_scenario("passive", duration=8.0, friction=None))
    compensated = metrics(run_scenario("passive", duration=8.0))
    # Unmodelled friction makes the free hand lag towards the edge of H-DR; the ideal plant
    # tracks the desired velocity almost exactly, and so does the realistic one once the law
    # feeds the rig's measured friction forward (the default).
    assert ideal["max_error_m"] < 0.005
    assert real["max_error_m"] > 0.02
    assert compensated["max_error_m"] < 0.005


def test_bad_trajectory_and_parameters_get_clear_errors() -> None:
    with pytest.raises(TrajectoryError, match="workspace"):
        simulate(SIM_DEFAULT, Circle(center=(0.0, 0.75), radius=0.1), pt.Passive(), duration=1.0)
    with pytest.raises(TrajectoryError, match="singularity"):
        simulate(SIM_DEFAULT.replace(a=30.0), Circle(), pt.Passive(), duration=1.0)
    with pytest.raises(ParameterError, match="a_h"):
        run_scenario("assistive", a_h=0.5)
    with pytest.raises(KeyError, match="valid scenarios"):
        run_scenario("nope")
    with pytest.raises(ValueError, match="dt"):
        simulate(SIM_DEFAULT, Circle(), pt.Passive(), duration=1.0, dt=0.5)
