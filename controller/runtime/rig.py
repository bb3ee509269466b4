"""The rig interface the runtime drives, a simulated backend and a hardware-shaped one.

A rig is read once and written once per control period. :class:`SimulatedRig` integrates the
true plant of :mod:`controller.sim.plant` with a simulated patient; :class:`HardwareRig`
turns a device driver's raw counts and volts into the same readings.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams
from controller.arm.xy import XYGantry, XYParams
from controller.paths.trajectories import Trajectory
from controller.sim import patients as pt
from controller.sim.gantry import NOMINAL_GANTRY, GantryPlant, gantry_rig_force, gantry_rig_step
from controller.sim.plant import PlantParams, drive_table, hand, rig_force, rig_step

Vec = NDArray[np.float64]


class RigReading(NamedTuple):
    """One sensor sample: time stamp (s, monotonic), joints (rad, rad/s), handle force (N).
    Immutable, and a named tuple rather than a frozen dataclass: it is built every tick, and
    a frozen dataclass's constructor costs twice as much."""

    stamp: float
    q: Vec
    qd: Vec
    f_h: Vec


#: An xy gantry's reach of the hand, ``(x_lo, x_hi, y_lo, y_hi)`` m in the base frame.
Box = tuple[float, float, float, float]


class Rig(Protocol):
    """What the control loop needs from a robot: ``arm`` is the nominal model the law starts
    from, a planar 2-link arm or an XY gantry (whose rig also states its ``workspace``,
    :data:`Box`; :func:`controller.runtime.kinematics.kinematics_of`)."""

    @property
    def arm(self) -> TwoLinkParams | XYParams: ...

    def read(self) -> RigReading:
        """The latest sensor sample (never blocks longer than a fraction of a period)."""
        ...

    def write(self, tau: Vec) -> None:
        """Command joint torques (N·m) until the next write."""
        ...

    def enable(self) -> None: ...

    def disable(self) -> None:
        """Remove motor power (the amplifiers' own brake/short applies)."""
        ...

    @property
    def enabled(self) -> bool: ...


class SimulatedRig:
    """The simulated 2-link rig: true dynamics, friction, actuator limits, sensor noise and a
    simulated patient, advanced by one control period on every :meth:`write`.

    The patient's force inputs are precomputed in windows of ``window`` seconds (with a
    second of overlap, so lagging intents see their past) along ``exercise`` on the rig's
    own clock, which starts when the rig is created: the simulated patient knows the task
    but not when the therapist starts the session. Time advances only when the loop writes,
    so the rig is deterministic for a given seed whatever the loop's timing.

    A write is one compiled call (:func:`~controller.sim.plant.rig_step`): it steps the
    plant and computes the noise-free patient force the next :meth:`read` reports, unless
    the next step lies in the next window, whose drive that read loads first.
    """

    _force = staticmethod(rig_force)  # the compiled plant: the patient's force, a period
    _step = staticmethod(rig_step)

    def __init__(
        self,
        plant: PlantParams,
        patient: pt.PatientModel,
        exercise: Trajectory,
        *,
        dt: float = 1e-3,
        seed: int = 0,
        window: float = 10.0,
        start: Vec | None = None,
    ) -> None:
        self.arm = plant.arm
        self.plant = plant
        self.patient = patient
        self.exercise = exercise
        self.dt = dt
        self.window = window  # s, fixed at construction
        self._per = round(window / dt)  # steps per window
        self._packed = plant.pack()
        self._rng = np.random.default_rng(seed)
        self._noise_rng = np.random.default_rng([seed, 1])
        # sensor noise drawn 1024 readings at a time (the same stream as one draw per read),
        # as rows added to the state: [-0.0 (2; adds nothing, not even to -0.0), joint
        # velocity rad/s (2), force N (2)]
        self._noise = np.empty((0, 6))
        self._noise_i = 0
        x0 = exercise.sample(np.array([0.0])).x[0] if start is None else np.asarray(start)
        q = self._joints_at(x0)
        # [q rad (2), q̇ rad/s (2), noise-free f_h N (2) at step `_ready`]; _y its joint state
        self._state = np.array([q[0], q[1], 0.0, 0.0, 0.0, 0.0])
        self._y = self._state[:4]
        self._ready = -1  # the step whose f_h is in _state[4:6], -1 for none
        self._k = 0
        self._enabled = False
        self._window_start = -1
        self._window_end = -1  # first step after the current window
        self._lead = 0
        self._table, self._spastic = drive_table(pt.PatientDrive.zero(1).compiled())
        self._prefetch: dict[int, tuple[int, Vec, Vec]] = {}
        self._prefetching: threading.Thread | None = None

    def _joints_at(self, x: Vec) -> Vec:
        """The plant's joints that put the hand at ``x`` (m)."""
        return TwoLinkArm(self.plant.arm).ik(x)

    @property
    def enabled(self) -> bool:
        return self._enabled

    def enable(self) -> None:
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False

    @property
    def time(self) -> float:
        """Rig time, s."""
        return self._k * self.dt

    def _compute_window(self, start: int) -> tuple[int, Vec, Vec]:
        """``(lead, table, spastic)``: the drive of the window from step ``start``, as a
        :func:`~controller.sim.plant.drive_table` whose row 0 is step ``start - lead``."""
        lead = min(round(1.0 / self.dt), start)
        t = np.arange(start - lead, start + self._per) * self.dt
        drive = self.patient.drive(t, self.exercise.sample(t), self._rng)
        return (lead, *drive_table(drive.compiled()))

    @property
    def friction(self) -> JointFriction | None:
        """The rig's joint friction as measured (the simulated plant's, exactly): the law
        feeds it forward at ``q̇_r``; ``None`` for a rig whose friction is not known."""
        return self.plant.friction_model()

    def adaptation_deadzone(self, k_s: tuple[float, ...]) -> float:
        """The adaptation's dead-zone (N·m) for sliding gains ``k_s``: the sliding torque the
        velocity noise alone produces, friction being compensated."""
        return self.plant.adaptation_deadzone(k_s, compensated=True)

    def _prefetch_window(self, start: int) -> None:
        self._prefetch[start] = self._compute_window(start)

    def _window_index(self) -> int:
        """Index of the current step in the patient's drive; the next window is computed on
        a helper thread while this one is used, so the loop never waits for it."""
        k = self._k
        if not self._window_start <= k < self._window_end:
            per = self._per
            start = (k // per) * per
            worker = self._prefetching
            if worker is not None:
                worker.join()
                self._prefetching = None
            ready = self._prefetch.pop(start, None)
            self._lead, self._table, self._spastic = (
                ready if ready is not None else self._compute_window(start)
            )
            self._window_start, self._window_end = start, start + per
            self._prefetching = threading.Thread(
                target=self._prefetch_window, args=(start + per,), daemon=True
            )
            self._prefetching.start()
        return k - self._window_start + self._lead

    def read(self) -> RigReading:
        y = self._state
        if self._ready != self._k:  # first read, or the first of a window
            i = self._window_index()
            self._force(self._packed, self._table, self._spastic, y, i)
            self._ready = self._k
        if self._noise_i >= len(self._noise):
            self._noise = self._noise_block()
            self._noise_i = 0
        r = y + self._noise[self._noise_i]
        self._noise_i += 1
        return RigReading(stamp=self._k * self.dt, q=r[0:2], qd=r[2:4], f_h=r[4:6])

    def _noise_block(self) -> Vec:
        """The sensor noise of the next 1024 readings (rows as in ``_noise``)."""
        draw = self._noise_rng.standard_normal((1024, 4))
        block = np.empty((1024, 6))
        block[:, 0:2] = -0.0
        block[:, 2:4] = draw[:, 2:4] * self.plant.velocity_noise
        block[:, 4:6] = draw[:, 0:2] * self.plant.force_noise
        return block

    def write(self, tau: Vec) -> None:
        i = self._window_index()
        t0, t1 = (float(tau[0]), float(tau[1])) if self._enabled else (0.0, 0.0)
        k = self._k + 1
        i_next = i + 1 if k < self._window_end else -1
        self._step(
            self._packed,
            self._table,
            self._spastic,
            self._state,
            t0,
            t1,
            self.dt,
            self.plant.substeps,
            i,
            i_next,
        )
        self._k = k
        self._ready = k if i_next >= 0 else -1

    def hand(self) -> Vec:
        """True hand position (m), for tests and demos."""
        return np.array(hand(self._packed, self._y[0], self._y[1]))


class SimulatedXYRig(SimulatedRig):
    """The simulated XY gantry (:class:`~controller.sim.gantry.GantryPlant`: its true
    masses, friction, motors' peak force, sensor noise) with a simulated patient, exactly as
    :class:`SimulatedRig` otherwise (windows of patient drive, one compiled call a write).
    Its joints are the carriages (m, m/s), its commands motor forces (N); ``arm`` is the
    gantry the controller believes in (``model``), ``workspace`` the hand's reach (m)."""

    _force = staticmethod(gantry_rig_force)
    _step = staticmethod(gantry_rig_step)

    def __init__(
        self,
        plant: GantryPlant,
        patient: pt.PatientModel,
        exercise: Trajectory,
        *,
        workspace: Box,
        model: XYParams = NOMINAL_GANTRY,
        dt: float = 1e-3,
        seed: int = 0,
        window: float = 10.0,
        start: Vec | None = None,
    ) -> None:
        super().__init__(
            plant,  # type: ignore[arg-type]
            patient,
            exercise,
            dt=dt,
            seed=seed,
            window=window,
            start=start,
        )
        self.arm = model  # type: ignore[assignment]
        self.gantry = plant
        self.workspace = workspace

    def _joints_at(self, x: Vec) -> Vec:
        return XYGantry(self.plant.arm).ik(x)  # type: ignore[arg-type]

    @property
    def friction(self) -> JointFriction | None:
        """The gantry's axis friction as measured (the simulated plant's, exactly)."""
        return self.gantry.friction_model()

    def adaptation_deadzone(self, k_s: tuple[float, ...]) -> float:
        """:meth:`GantryPlant.adaptation_deadzone` (N) for sliding gains ``k_s`` (N·s/m)."""
        return self.gantry.adaptation_deadzone(k_s)

    def hand(self) -> Vec:
        """True hand position (m)."""
        return XYGantry(self.gantry.arm).fk(self._y[0:2].copy())


class RigFault(RuntimeError):  # noqa: N818 (the runtime's word for it)
    """A device reports a fault (a drive's error code, a silent drive, a stale force): the
    runtime latches it with torque off; the message says which device and why in words,
    ``code`` is the device's own error code when it gave one (CiA 402 0x603F / EMCY), kept
    in the fault event's snapshot as ``device_code``."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


class RigDriver(Protocol):
    """A device driver: raw encoder counts, force-sensor channels, motor current commands.
    Its methods raise :class:`RigFault` when a device faults."""

    def read_raw(self) -> tuple[float, NDArray[np.int64], NDArray[np.float64]]:
        """``(stamp s, encoder counts (2,), force-sensor channels (6,))``: volts of an
        analogue load cell, counts of a digital sensor (``force_matrix`` converts)."""
        ...

    def write_current(self, amps: NDArray[np.float64]) -> None: ...

    def set_power(self, on: bool) -> None: ...


@runtime_checkable
class VelocityDriver(Protocol):
    """A driver whose drives measure joint velocity themselves (CiA 402 0x606C)."""

    def velocity_raw(self) -> NDArray[np.float64]:
        """Encoder counts per second of the last :meth:`RigDriver.read_raw`."""
        ...


@dataclass(frozen=True)
class HardwareCalibration:
    """Unit conversions of a real rig.

    ``counts_per_rad`` per joint (signed: a negative one is a motor turning the other way)
    and ``offset_counts`` the counts at ``q = 0``; ``force_matrix`` (2, 6) maps the sensor's
    channels to the planar handle force (N) in the frame of ``force_frame``: ``link2``
    turns with ``q1 + q2`` (the runtime rotates it), ``base`` does not; ``force_bias`` N is
    subtracted in that frame first; ``torque_constant`` N·m/A per joint (gear ratio and
    direction included); velocity from the driver when it measures it
    (:class:`VelocityDriver`), else by finite difference with a first-order low-pass of
    ``velocity_cutoff`` Hz.
    """

    counts_per_rad: tuple[float, float]
    force_matrix: tuple[tuple[float, ...], tuple[float, ...]]
    torque_constant: tuple[float, float]
    velocity_cutoff: float = 50.0
    offset_counts: tuple[float, float] = (0.0, 0.0)
    force_frame: Literal["link2", "base"] = "link2"
    force_bias: tuple[float, float] = (0.0, 0.0)


class HardwareRig:
    """A real rig behind a :class:`RigDriver`; everything above the driver (units,
    velocity estimate, frames) is done here."""

    def __init__(
        self,
        driver: RigDriver,
        calibration: HardwareCalibration,
        arm: TwoLinkParams | XYParams,
        *,
        workspace: Box | None = None,
    ) -> None:
        if isinstance(arm, XYParams) and workspace is None:
            raise ValueError("an xy gantry's rig needs its workspace (x_lo, x_hi, y_lo, y_hi)")
        self.driver = driver
        self.calibration = calibration
        self.arm = arm
        self.workspace = workspace  # an xy gantry's reach of the hand, m
        self._enabled = False
        self._last: tuple[float, Vec] | None = None
        self._qd = np.zeros(2)
        c = calibration
        self._per_rad = np.asarray(c.counts_per_rad, dtype=float)
        self._offset = np.asarray(c.offset_counts, dtype=float)
        self._force = np.asarray(c.force_matrix, dtype=float)
        self._bias = np.asarray(c.force_bias, dtype=float)
        self._per_amp = np.asarray(c.torque_constant, dtype=float)
        self._velocity = driver if isinstance(driver, VelocityDriver) else None
        self._turns = c.force_frame == "link2"

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def lifecycle(self) -> str:
        """The driver's lifecycle state (``active`` when it has none): a session starts only
        on an ``active`` rig."""
        return str(getattr(self.driver, "state", "active"))

    def enable(self) -> None:
        self.driver.set_power(True)
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False
        try:
            self.driver.write_current(np.zeros(2))
        finally:
            self.driver.set_power(False)

    def read(self) -> RigReading:
        stamp, counts, channels = self.driver.read_raw()
        q = (np.asarray(counts, dtype=float) - self._offset) / self._per_rad
        if self._velocity is not None:
            self._qd = self._velocity.velocity_raw() / self._per_rad
        elif self._last is not None and stamp > self._last[0]:
            dt = stamp - self._last[0]
            raw = (q - self._last[1]) / dt
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.calibration.velocity_cutoff * dt)
            self._qd = self._qd + alpha * (raw - self._qd)
        self._last = (stamp, q)
        local = self._force @ np.asarray(channels, dtype=float) - self._bias
        if not self._turns:
            return RigReading(stamp=stamp, q=q, qd=self._qd.copy(), f_h=local)
        angle = float(q[0] + q[1])
        c, s = math.cos(angle), math.sin(angle)
        f_h = np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
        return RigReading(stamp=stamp, q=q, qd=self._qd.copy(), f_h=f_h)

    def write(self, tau: Vec) -> None:
        self.driver.write_current(np.asarray(tau) / self._per_amp)


def monotonic() -> float:
    """Seconds from an arbitrary origin, for stamping hardware readings."""
    return time.monotonic()
