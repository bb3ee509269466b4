"""The simulated Cartesian XY gantry (``controller/arm/xy.py``) under the general law, and
the paper's three tests on it (``rehab sim --kinematics xy --scenario paper-i``).

The plant: two carriages with their true moving masses ``m_x, m_y`` (kg), viscous friction
``b`` (N·s/m) and Coulomb friction ``F_c`` (N, smoothed by ``tanh`` over ``v_ε``), driven by
the motor forces (N, clipped at the motors' peak) and the patient's force at the handle
through ``Sᵀ``: ``m q̈ = u + Sᵀ f_h − b q̇ − F_c tanh(q̇ / v_ε)``, integrated with
semi-implicit Euler over ``substeps`` per control period. The sensors add noise
(velocity, force). The law is the product's general ``control_step`` with the nominal
gantry's model (its ``θ̂`` adapts within the gantry's plausible box); the patients are the
simulator's own nine (``controller.sim.patients``), their forces from the same
``human_force`` the 2-link simulator uses. The exercise clock advances at the law's path
rate (``Reference.rate``), as on the rig.

The log has the 2-link simulator's columns (``controller.sim.loop.COLUMNS``), so the
paper's band figures read it alike; the entries a gantry has not (``θ̂₄``, ``det``) are 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.xy import XYGantry, XYParams
from controller.law import LawParams, Region, radii
from controller.law.presets import SIM_DEFAULT
from controller.law.step import Desired, LawState, control_step
from controller.paths.trajectories import Circle, Trajectory
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.plant import DriveArrays, _table_drive, human_force
from controller.sim.scenarios import SCENARIOS, Scenario

#: Where the gantry's hand is at ``q = 0``: the centre of the exercises' circle (m), so
#: the carriages run ±15 cm about their middle.
GANTRY_ORIGIN = (0.0, 0.45)
#: The simulated gantry's reach of the hand, ``(x_lo, x_hi, y_lo, y_hi)`` m: the example
#: rig file's (controller/hardware/examples/xy-gantry.toml, ``[workspace]``).
GANTRY_WORKSPACE = (-0.25, 0.25, 0.25, 0.65)
#: The gantry the controller believes in (the example rig file's nominal masses, N·s/m).
NOMINAL_GANTRY = XYParams(
    mass_x=6.0, mass_y=2.5, viscous_x=8.0, viscous_y=5.0, origin=GANTRY_ORIGIN
)
#: The simulated gantry: a handle and a resting forearm heavier than drawn (×1.3), stiffer
#: belts (×1.25 viscous); inside the plausible box.
TRUE_GANTRY = XYParams(
    mass_x=7.8, mass_y=3.25, viscous_x=10.0, viscous_y=6.25, origin=GANTRY_ORIGIN
)
#: The law on the gantry: the clinical preset, with sliding gains in N·s/m for its masses
#: (K_s / m ≈ 38 s⁻¹ per axis; the 2-link's are N·m·s/rad for inertias of 0.2–0.8 kg·m²;
#: at 10 s⁻¹ the hand lagged the circle by twice as much) and its motors' peak force.
GANTRY_LAW = SIM_DEFAULT.replace(K_s=(300.0, 125.0), torque_limit=(150.0, 100.0))


@dataclass(frozen=True)
class GantryPlant:
    """The simulated gantry's physics and sensors (SI units)."""

    arm: XYParams = TRUE_GANTRY
    coulomb: tuple[float, float] = (3.0, 2.0)  # N
    v_eps: float = 0.005  # m/s, the Coulomb term's smoothing
    force_peak: tuple[float, float] = (150.0, 100.0)  # N, what the motors can give
    velocity_noise: float = 0.002  # m/s, standard deviation
    force_noise: float = 0.3  # N, standard deviation
    substeps: int = 4

    @classmethod
    def ideal(cls, arm: XYParams = TRUE_GANTRY) -> GantryPlant:
        """No friction, no noise, motors that never saturate."""
        return cls(
            arm=XYParams(
                mass_x=arm.mass_x, mass_y=arm.mass_y, viscous_x=0.0, viscous_y=0.0,
                origin=arm.origin,
            ),
            coulomb=(0.0, 0.0),
            force_peak=(math.inf, math.inf),
            velocity_noise=0.0,
            force_noise=0.0,
        )  # fmt: skip

    def step(
        self,
        q: NDArray[np.float64],
        qd: NDArray[np.float64],
        u: NDArray[np.float64],
        f_h: NDArray[np.float64],
        dt: float,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The carriages' positions (m) and velocities (m/s) after ``dt`` s under the motor
        forces ``u`` (N, clipped at :attr:`force_peak`) and the hand force ``f_h`` (N)."""
        a = self.arm
        masses = np.array([a.mass_x, a.mass_y])
        viscous = np.array([a.viscous_x, a.viscous_y])
        coulomb = np.asarray(self.coulomb)
        push = np.diag(np.asarray(a.scale, dtype=float)).T @ f_h
        drive = np.clip(u, -np.asarray(self.force_peak), np.asarray(self.force_peak)) + push
        h = dt / self.substeps
        for _ in range(self.substeps):  # semi-implicit Euler
            drag = viscous * qd + coulomb * np.tanh(qd / self.v_eps)
            qd = qd + h * (drive - drag) / masses
            q = q + h * qd
        return q, qd

    def friction_model(self) -> JointFriction:
        """The plant's friction as the law would feed it forward (measured on the rig)."""
        return JointFriction((self.arm.viscous_x, self.arm.viscous_y), self.coulomb, self.v_eps)

    def adaptation_deadzone(self, k_s: tuple[float, ...]) -> float:
        """The adaptation's dead-zone (N) for sliding gains ``k_s`` (N·s/m), friction being
        fed forward: the spread of ``‖K_s s‖`` the velocity noise alone produces (as
        :meth:`controller.sim.plant.PlantParams.adaptation_deadzone`, compensated)."""
        k = (k_s * 2)[:2] if len(k_s) == 1 else k_s
        return math.hypot(self.velocity_noise * k[0], self.velocity_noise * k[1])

    def pack(self) -> NDArray[np.float64]:
        """``[m(2) kg, b(2) N·s/m, S(2), x0(2) m, F_c(2) N, v_ε m/s, peak(2) N]`` (indices
        0–12) for the compiled rig (:func:`gantry_rig_step`)."""
        a = self.arm
        return np.array(
            [
                a.mass_x,
                a.mass_y,
                a.viscous_x,
                a.viscous_y,
                *a.scale,
                *a.origin,
                *self.coulomb,
                self.v_eps,
                *self.force_peak,
            ],
            dtype=np.float64,
        )


@numba.njit(cache=True, inline="always")
def _gantry_force_into(
    P: NDArray[np.float64], y: NDArray[np.float64], k: int, drive: DriveArrays
) -> None:
    """``y[4:6] =`` the patient's force (N) of drive step ``k`` at the carriages' state
    ``y[0:4] = [q m (2), q̇ m/s (2)]`` (the hand at ``S q + x0``)."""
    x0, x1 = P[4] * y[0] + P[6], P[5] * y[1] + P[7]
    y[4], y[5] = human_force(k, x0, x1, P[4] * y[2], P[5] * y[3], drive)


@numba.njit(cache=True)
def gantry_rig_force(
    P: NDArray[np.float64],
    table: NDArray[np.float64],
    spastic: NDArray[np.float64],
    y: NDArray[np.float64],
    k: int,
) -> None:
    """:func:`controller.sim.plant.rig_force` of the gantry packed in ``P``
    (:meth:`GantryPlant.pack`)."""
    _gantry_force_into(P, y, k, _table_drive(table, spastic))


@numba.njit(cache=True)
def gantry_rig_step(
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
    """:func:`controller.sim.plant.rig_step` of the gantry: the motor forces ``(t0, t1)``
    (N; non-finite → 0, clipped at the motors' peak) and the patient's force ``y[4:6]``
    (N, through ``Sᵀ``) held over one period, :meth:`GantryPlant.step`'s semi-implicit
    Euler; then the force of drive row ``k_next`` at the new state when ``k_next >= 0``."""
    if not (math.isfinite(t0) and math.isfinite(t1)):
        t0 = 0.0
        t1 = 0.0
    u0 = min(P[11], max(-P[11], t0)) + P[4] * y[4]
    u1 = min(P[12], max(-P[12], t1)) + P[5] * y[5]
    q0, q1, w0, w1 = y[0], y[1], y[2], y[3]
    h = dt / substeps
    for _ in range(substeps):
        w0 += h * (u0 - P[2] * w0 - P[8] * math.tanh(w0 / P[10])) / P[0]
        w1 += h * (u1 - P[3] * w1 - P[9] * math.tanh(w1 / P[10])) / P[1]
        q0 += h * w0
        q1 += h * w1
    y[0], y[1], y[2], y[3] = q0, q1, w0, w1
    if k_next >= 0:
        _gantry_force_into(P, y, k_next, _table_drive(table, spastic))


@dataclass
class GantryResult:
    """Logged samples of one gantry run (``loop.COLUMNS``), every control period."""

    scenario: str
    params: LawParams
    plant: GantryPlant
    dt: float
    log: NDArray[np.float64]
    trajectory: Trajectory
    extra: dict[str, Any] = field(default_factory=dict)


def _drive_arrays(drive: pt.PatientDrive) -> tuple[NDArray[np.float64], ...]:
    spastic = np.array([drive.spastic_gain, drive.spastic_threshold, drive.hill_speed])
    return (drive.x_int, drive.xd_int, drive.k_int, drive.d_int, drive.f_ext, spastic)


def simulate_gantry(
    params: LawParams,
    trajectory: Trajectory,
    patient: pt.PatientModel,
    *,
    duration: float,
    plant: GantryPlant | None = None,
    model: XYParams = NOMINAL_GANTRY,
    dt: float = 1e-3,
    seed: int = 0,
    feed_friction: bool = True,
    name: str = "",
) -> GantryResult:
    """Run the general law on the simulated gantry for ``duration`` s at period ``dt``
    (s); the hand starts at rest on the desired path's first point. ``feed_friction``: the
    law feeds the plant's measured friction forward (the product's default on a rig)."""
    plant = plant or GantryPlant()
    rng = np.random.default_rng(seed)
    n = round(duration / dt)
    true, arm = XYGantry(plant.arm), XYGantry(model)
    grid = np.arange(n) * dt
    drive = _drive_arrays(patient.drive(grid, trajectory.sample(grid), rng))
    friction = plant.friction_model() if feed_friction else None
    pset = model.plausible_set()
    peak = np.asarray(plant.force_peak)
    S = np.diag(np.asarray(plant.arm.scale, dtype=float))
    start = trajectory.sample(np.array([0.0]))
    q = true.ik(start.x[0])
    qd = np.zeros(2)
    state = LawState(arm.theta())
    log = np.zeros((n, L.N_COLS))
    clock = 0.0
    for k in range(n):
        x = true.fk(q)
        v = S @ qd
        f_true: NDArray[np.float64] = np.array(
            human_force(k, x[0], x[1], v[0], v[1], drive)  # type: ignore[arg-type]
        )
        qd_meas = qd + rng.normal(0.0, plant.velocity_noise, 2) if plant.velocity_noise else qd
        f_meas = f_true + rng.normal(0.0, plant.force_noise, 2) if plant.force_noise else f_true
        sample = trajectory.sample(np.array([clock]))
        desired = Desired(sample.x[0], sample.xd[0], sample.xdd[0])
        out = control_step(
            params, arm, q, qd_meas, f_meas, desired, state, dt, pset, friction=friction
        )
        state = out.state
        u = np.clip(out.tau, -peak, peak)
        q, qd = plant.step(q, qd, u, f_true, dt)
        ref = out.ref
        row = log[k]
        row[L.C_T] = k * dt
        row[L.C_Q : L.C_Q + 2] = q
        row[L.C_QD : L.C_QD + 2] = qd
        row[L.C_X : L.C_X + 2] = true.fk(q)
        row[L.C_XD : L.C_XD + 2] = S @ qd
        row[L.COL["xs0"] : L.COL["xs0"] + 2] = desired.x
        row[L.C_FH : L.C_FH + 2] = f_true
        row[L.C_TAU : L.C_TAU + 2] = u
        row[L.C_REGION] = out.region.code
        row[L.C_SECTOR] = out.sector.code
        row[L.C_KAPPA] = ref.kappa
        row[L.COL["w"]] = ref.w
        row[L.C_DL : L.C_DL + 2] = ref.delta_x
        row[L.C_TH : L.C_TH + 4] = state.theta_hat
        row[L.C_GUARD] = float(ref.guard)
        row[L.C_TSAT] = float(out.torque_saturated)
        row[L.C_ASAT] = float(out.torque_saturated or bool(np.any(np.abs(out.tau) >= peak)))
        row[L.C_FSAT] = float(out.force_saturated)
        row[L.C_R] = ref.r
        clock += ref.rate * dt
    return GantryResult(name, params, plant, dt, log, trajectory)


def run_gantry_scenario(
    name: str,
    *,
    duration: float | None = None,
    seed: int = 0,
    plant: GantryPlant | None = None,
    feed_friction: bool = True,
    patient: pt.PatientModel | None = None,
    **overrides: Any,
) -> GantryResult:
    """The named scenario of :data:`~controller.sim.scenarios.SCENARIOS` on the gantry."""
    sc: Scenario = SCENARIOS[name]
    values: dict[str, Any] = {"a_h": sc.a_h}
    values.update({k: v for k, v in overrides.items() if v is not None})
    trajectory = sc.trajectory()
    if isinstance(trajectory, Circle):  # the circle about the gantry's middle
        trajectory = Circle(
            center=GANTRY_ORIGIN, radius=trajectory.radius, period=trajectory.period
        )
    return simulate_gantry(
        GANTRY_LAW.replace(**values),
        trajectory,
        patient if patient is not None else sc.patient(),
        duration=sc.duration if duration is None else duration,
        plant=plant,
        seed=seed,
        feed_friction=feed_friction,
        name=name,
    )


def gantry_metrics(result: GantryResult) -> dict[str, Any]:
    """JSON-ready summary of a gantry run: regions, errors, forces, the final state."""
    log = result.log
    region = log[:, L.C_REGION].astype(int)
    speed = np.hypot(log[:, L.C_XD], log[:, L.C_XD + 1])
    return {
        "scenario": result.scenario,
        "kinematics": "xy",
        "duration_s": log.shape[0] * result.dt,
        "radii_m": radii(result.params).as_dict(),
        "time_fraction": {reg.value: float(np.mean(region == reg.code)) for reg in Region},
        "rms_error_m": float(np.sqrt(np.mean(log[:, L.C_R] ** 2))),
        "max_error_m": float(np.max(log[:, L.C_R])),
        "max_human_force_N": float(np.max(np.hypot(log[:, L.C_FH], log[:, L.C_FH + 1]))),
        "max_force_N": float(np.max(np.abs(log[:, L.C_TAU : L.C_TAU + 2]))),
        "final_region": Region.from_code(int(region[-1])).value,
        "final_speed_m_s": float(speed[-1]),
        "max_speed_m_s": float(np.max(speed)),
        "theta_hat_final": [float(v) for v in log[-1, L.C_TH : L.C_TH + 4]],
        "theta_true": [float(v) for v in result.plant.arm.theta()],
    }
