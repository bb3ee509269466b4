"""A rig controller process: the core, its fixed-rate loop, the sender and the Zenoh link."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import zenoh

from controller.law import LawParams
from controller.law.presets import SIM_DEFAULT
from controller.paths.trajectories import build_trajectory
from controller.protocol.messages import Exercise
from controller.protocol.pki import Identity
from controller.runtime.core import ControlCore
from controller.runtime.frames import reload_journals
from controller.runtime.kinematics import kinematics_of
from controller.runtime.limits import RuntimeLimits
from controller.runtime.link import RigLink, Sender, zenoh_config
from controller.runtime.loop import FixedRateLoop
from controller.runtime.rig import Rig, SimulatedRig, SimulatedXYRig
from controller.sim import patients as pt
from controller.sim.gantry import GANTRY_LAW, GANTRY_WORKSPACE, GantryPlant
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM

DEFAULT_EXERCISE = Exercise()


def simulated_rig(
    patient: str = "passive",
    *,
    seed: int = 0,
    exercise: Exercise | None = None,
    rate_hz: float = 1000.0,
    plant: PlantParams | None = None,
) -> SimulatedRig:
    """A simulated rig with the named patient model (defaults of each model)."""

    model = pt.make_patient(patient)
    return SimulatedRig(
        plant or PlantParams(arm=TRUE_ARM),
        model,
        build_trajectory(exercise or DEFAULT_EXERCISE),
        dt=1.0 / rate_hz,
        seed=seed,
    )


def simulated_xy_rig(
    patient: str = "passive",
    *,
    seed: int = 0,
    exercise: Exercise | None = None,
    rate_hz: float = 1000.0,
    plant: GantryPlant | None = None,
) -> SimulatedXYRig:
    """A simulated XY gantry (:class:`~controller.sim.gantry.GantryPlant`, the example rig
    file's reach) with the named patient model."""
    return SimulatedXYRig(
        plant or GantryPlant(),
        pt.make_patient(patient),
        build_trajectory(exercise or DEFAULT_EXERCISE),
        workspace=GANTRY_WORKSPACE,
        dt=1.0 / rate_hz,
        seed=seed,
    )


def default_limits(rig: Rig, **overrides: Any) -> RuntimeLimits:
    """The runtime's limits for a simulated rig: a gantry's motors' peak force (N) as its
    torque limit, the defaults otherwise; ``overrides`` as :class:`RuntimeLimits` takes."""
    values: dict[str, Any] = {}
    if isinstance(rig, SimulatedXYRig):
        values["torque"] = rig.gantry.force_peak
    values.update(overrides)
    return RuntimeLimits(**values)


def default_law(rig: Rig) -> LawParams:
    """The law a rig starts with: the clinical preset with a 3 cm free region, on a gantry
    with its sliding gains (N·s/m) and force limits (N) (:data:`GANTRY_LAW`)."""
    base = GANTRY_LAW if kinematics_of(rig).name == "xy" else SIM_DEFAULT
    return base.replace(a_h=0.03)


class RigNode:
    """Runs one rig: ``with RigNode(...) as node: ...`` starts the loop and the link."""

    def __init__(
        self,
        rig_id: str,
        rig: Rig,
        *,
        params: LawParams | None = None,
        exercise: Exercise | None = None,
        limits: RuntimeLimits | None = None,
        rate_hz: float = 1000.0,
        mode: str = "peer",
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        journal_dir: Path | None = None,
        identity: Identity | None = None,
        acl_rigs: Sequence[str] | None = None,
        loop_options: Mapping[str, Any] | None = None,
    ) -> None:
        self.core = ControlCore(
            rig_id,
            rig,
            params or default_law(rig),
            exercise or DEFAULT_EXERCISE,
            limits=limits,
            dt=1.0 / rate_hz,
            journal_dir=journal_dir,
        )
        self.rig = rig
        # Journals a previous process of this rig left (a crash, kill -9): served to replay
        # queries again and offered to the server until it has stored them.
        self.reloaded = reload_journals(journal_dir, rig_id) if journal_dir is not None else {}
        self.core.journals.update(self.reloaded)
        # loop_options: FixedRateLoop's keywords (the HIL bench keeps the 0.1 ms switch
        # interval throughout, switch_hold_s=0, so its simulated devices are not starved)
        self.loop = FixedRateLoop(self.core, rate_hz, **(loop_options or {}))
        # With an identity: mutual TLS and the access-control lists (controller.protocol.acl).
        self._conf = zenoh_config(mode, listen, connect, identity=identity, rigs=acl_rigs)
        self.session: zenoh.Session | None = None
        self.link: RigLink | None = None
        self.sender: Sender | None = None

    def start(self) -> RigNode:
        # Compile the law first: the rig joins the bus (its liveliness token) only once its
        # loop can answer, so a server never configures a rig that is still compiling.
        self.core.warm_up()
        self.session = zenoh.open(self._conf)
        self.link = RigLink(self.session, self.core)
        self.sender = Sender(self.core, self.link, self.loop)
        self.sender.offers = set(self.reloaded)
        self.rig.enable()
        self.loop.start()
        self.sender.start()
        return self

    def stop(self) -> None:
        self.loop.stop()
        if self.loop.is_alive():
            self.loop.join(timeout=2.0)
        self.rig.disable()
        if self.sender is not None:
            self.sender.stop()
            self.sender.join(timeout=2.0)
        if self.link is not None:
            self.link.close()
        if self.session is not None:
            self.session.close()

    def __enter__(self) -> RigNode:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
