"""Named simulation scenarios and the runner that turns one into a :class:`SimResult`.

Scenarios follow the paper's pilot tests — ``assistive`` (test i, ``a_h = 0``), ``parallel``
and ``perpendicular`` (test ii), ``spike`` (test iii) — plus one per simulated patient. All run
on the clinically sized preset of :mod:`controller.law.presets` with the rig of
:class:`~controller.sim.plant.PlantParams` (friction, actuator limits, sensor noise) and a
controller whose initial ``θ̂`` is the nominal arm, not the true one, and which feeds the
rig's measured joint friction forward (``friction=None`` runs the law without it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams
from controller.law import LawParams, radii
from controller.law.fast2dof import pack
from controller.law.presets import SIM_DEFAULT
from controller.law.projection import ParameterSet
from controller.paths.trajectories import Circle, Trajectory, validate
from controller.sim import patients as pt
from controller.sim.loop import N_COLS, STOP_REASONS, run_loop
from controller.sim.plant import PlantParams

#: The nominal arm the controller believes in (errata §7).
NOMINAL_ARM = TwoLinkParams()
#: The arm the plant really is: heavier forearm with handle and load cell.
TRUE_ARM = TwoLinkParams(m1=3.3, m2=2.5, lc1=0.21, lc2=0.27, I1=0.045, I2=0.036)


@dataclass(frozen=True)
class Scenario:
    """A named experiment: patient, H-DR radius, exercise and duration (s)."""

    name: str
    description: str
    patient: Callable[[], pt.PatientModel]
    a_h: float
    duration: float = 20.0
    trajectory: Callable[[], Trajectory] = Circle


def _scenarios() -> dict[str, Scenario]:
    band = 0.03
    items = [
        Scenario(
            "assistive",
            "paper test (i): robot-dominant tracking of a passive arm, a_h = 0",
            pt.Passive,
            0.0,
        ),
        Scenario(
            "parallel",
            "paper test (ii): the patient pushes 5 N along the path in H-DR",
            lambda: pt.Push(direction="parallel", magnitude=5.0, start=1.0),
            band,
        ),
        Scenario(
            "perpendicular",
            "paper test (ii): the patient pushes 5 N across the path",
            lambda: pt.Push(direction="perpendicular", magnitude=5.0, start=1.0),
            band,
        ),
        Scenario(
            "spike",
            "paper test (iii): a 250 N, 0.3 s force spike drives the hand into S-SR",
            lambda: pt.Spike(time=4.0, duration=0.3, magnitude=250.0),
            band,
            10.0,
        ),
        Scenario("passive", "a passive arm in the free band", pt.Passive, band),
        Scenario(
            "intent",
            "the patient pulls toward their own, lagging idea of the path",
            lambda: pt.IntentFollowing(lag=0.4),
            band,
        ),
        Scenario(
            "tremor", "5 Hz, 3 N tremor on a passive arm", lambda: pt.Tremor(amplitude=3.0), band
        ),
        Scenario(
            "spasticity",
            "velocity-dependent resistance above 0.05 m/s",
            lambda: pt.Spasticity(gain=40.0),
            band,
        ),
        Scenario(
            "fatigue",
            "intent-following whose strength decays with a 10 s time constant",
            lambda: pt.Fatigue(tau=10.0),
            band,
            30.0,
        ),
        Scenario(
            "conflicting",
            "the patient pushes 8 N against the direction of motion",
            lambda: pt.Conflicting(mode="against"),
            band,
        ),
    ]
    return {s.name: s for s in items}


SCENARIOS: dict[str, Scenario] = _scenarios()


@dataclass
class SimResult:
    """Logged samples of one run (columns ``loop.COLUMNS``); ``dt`` is the time between log
    rows (the control period times ``log_every``)."""

    scenario: str
    params: LawParams
    plant: PlantParams
    dt: float
    log: NDArray[np.float64]
    stop_reason: str
    trajectory: Trajectory
    patient_force_zero: NDArray[np.bool_]
    extra: dict[str, Any] = field(default_factory=dict)


def simulate(
    params: LawParams,
    trajectory: Trajectory,
    patient: pt.PatientModel,
    *,
    duration: float,
    plant: PlantParams | None = None,
    dt: float = 1e-3,
    seed: int = 0,
    theta0: NDArray[np.float64] | None = None,
    start_offset: tuple[float, float] = (0.0, 0.0),
    start_velocity: tuple[float, float] = (0.0, 0.0),
    name: str = "custom",
    parameter_set: ParameterSet | None = None,
    log_every: int = 1,
    friction: JointFriction | Literal["plant"] | None = "plant",
) -> SimResult:
    """Run the compiled loop for ``duration`` seconds at period ``dt``.

    The hand starts at rest (or with ``start_velocity``, m/s) at ``x_des(0) + start_offset``
    (m). ``theta0`` defaults to the nominal arm's ``θ``; ``θ̂`` is projected onto
    ``parameter_set`` (default: the plausible set of the nominal arm, which the controller
    believes in, with the dead-zone :meth:`PlantParams.adaptation_deadzone` of the rig;
    :meth:`ParameterSet.unbounded` gives the paper's plain update). ``friction`` is what the
    law feeds forward at ``q̇_r``: ``"plant"`` (default) the rig's measured friction
    (:meth:`PlantParams.friction_model`, with the noise-sized dead-zone), a
    :class:`JointFriction` (a mis-measured model, say), or ``None`` for none (the first
    version: friction unmodelled, with the friction-sized dead-zone). One log row
    is kept every ``log_every`` periods (long runs). Raises ``TrajectoryError`` for a path
    that leaves the workspace or brings a singularity inside TS-SR.
    """
    if not (isinstance(log_every, int) and log_every >= 1):
        raise ValueError(f"log_every = {log_every!r} must be a positive integer")
    plant = plant or PlantParams(arm=TRUE_ARM)
    if not (1e-4 <= dt <= 0.01):
        raise ValueError(f"dt = {dt!r} s must lie in [1e-4, 0.01]")
    if not (0.0 < duration <= 3600.0):
        raise ValueError(f"duration = {duration!r} s must lie in (0, 3600]")
    arm = plant.arm
    validate(trajectory, l1=arm.l1, l2=arm.l2, a_t=radii(params).a_t)
    n = round(duration / dt)
    t = np.arange(n) * dt
    desired = trajectory.sample(t)
    rng = np.random.default_rng(seed)
    drive = patient.drive(t, desired, rng)
    model = TwoLinkArm(NOMINAL_ARM if theta0 is None else arm)
    theta_init = model.theta() if theta0 is None else np.asarray(theta0, dtype=float)
    x_start = desired.x[0] + np.asarray(start_offset)
    q0 = TwoLinkArm(arm).ik(x_start)
    J = TwoLinkArm(arm).jacobian(q0)
    qd0 = np.linalg.solve(J, np.asarray(start_velocity, dtype=float))
    log = np.zeros((-(-n // log_every), N_COLS))
    noise_rng = np.random.default_rng([seed, 1])
    noise = noise_rng.standard_normal((n, 4)) * np.array(
        [plant.force_noise, plant.force_noise, plant.velocity_noise, plant.velocity_noise]
    )
    model_friction = plant.friction_model() if friction == "plant" else friction
    if parameter_set is None:
        deadzone = plant.adaptation_deadzone(
            params.gains_for(2)[0], compensated=model_friction is not None
        )
        parameter_set = NOMINAL_ARM.plausible_set(deadzone=deadzone)
    pset = parameter_set
    stop = run_loop(
        pack(params, arm, pset, friction=model_friction),
        plant.pack(),
        dt,
        plant.substeps,
        q0,
        qd0,
        theta_init,
        np.ascontiguousarray(np.hstack([desired.x, desired.xd, desired.xdd])),
        drive.compiled(),
        noise,
        params.speed_limit,
        log,
        log_every,
    )
    zero = (drive.k_int == 0.0) & (drive.d_int == 0.0) & ~np.any(drive.f_ext != 0.0, axis=1)
    zero &= drive.spastic_gain == 0.0
    zero = zero[::log_every]
    return SimResult(
        scenario=name,
        params=params,
        plant=plant,
        dt=dt * log_every,
        log=log,
        stop_reason=STOP_REASONS[int(stop)],
        trajectory=trajectory,
        patient_force_zero=zero,
    )


def scenario_params(scenario: Scenario, **overrides: Any) -> LawParams:
    """The preset law parameters with the scenario's ``a_h`` and any ``overrides``."""
    values: dict[str, Any] = {"a_h": scenario.a_h}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return SIM_DEFAULT.replace(**values)


def run_scenario(
    name: str,
    *,
    duration: float | None = None,
    seed: int = 0,
    plant: PlantParams | None = None,
    parameter_set: ParameterSet | None = None,
    log_every: int = 1,
    friction: JointFriction | Literal["plant"] | None = "plant",
    **overrides: Any,
) -> SimResult:
    """Run the named scenario; ``overrides`` replace law parameters (e.g. ``a_h=0.05``)."""
    if name not in SCENARIOS:
        valid = ", ".join(sorted(SCENARIOS))
        raise KeyError(f"unknown scenario {name!r}; valid scenarios: {valid}")
    scenario = SCENARIOS[name]
    params = scenario_params(scenario, **overrides)
    return simulate(
        params,
        scenario.trajectory(),
        scenario.patient(),
        duration=duration if duration is not None else scenario.duration,
        plant=plant,
        seed=seed,
        name=name,
        parameter_set=parameter_set,
        log_every=log_every,
        friction=friction,
    )
