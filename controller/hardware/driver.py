"""The rig driver: CiA 402 drives and a Net F/T sensor behind the runtime's ``RigDriver``,
with a rig lifecycle in the manner of ros2_control.

``unconfigured`` → :meth:`configure` (devices found, parameters written, PDOs mapped,
sensor streaming) → ``configured`` → :meth:`home` (absolute calibration checked, or the
drives' homing run) → ``homed`` → :meth:`set_power` on (the runtime's ``enable``) →
``active`` (the loop commands torque) → a device fault → ``error`` (latched with the
device's own code; reported once to the runtime as :class:`RigFault`, which stops with
torque off) → the therapist's Reset powers on again with a fault reset → ``active``.
:meth:`shutdown` goes back to ``unconfigured``. A rig that is not ``homed`` refuses power.

Units stay the devices' here (counts, counts/s, ‰ of rated torque, sensor counts); the
runtime's :class:`~controller.runtime.rig.HardwareRig` turns them into SI units and frames
with :func:`calibration`.
"""

from __future__ import annotations

import math
import threading
import time
from enum import StrEnum

import can
import numpy as np
from numpy.typing import NDArray

from controller.arm.planar2 import TwoLinkParams
from controller.arm.xy import XYParams
from controller.hardware import cia402
from controller.hardware.drives import DriveBus, DriveError, DriveFault
from controller.hardware.netft import ForceSample, NetFT, StaleForce
from controller.hardware.rigfile import RigFile, TwoLinkDynamics, XYDynamics
from controller.runtime.rig import HardwareCalibration, HardwareRig, RigFault


class Lifecycle(StrEnum):
    UNCONFIGURED = "unconfigured"
    CONFIGURED = "configured"
    HOMED = "homed"
    ACTIVE = "active"
    ERROR = "error"


class NotReady(RigFault):
    """The rig is asked for power before it is configured and homed."""


class CanopenRigDriver:
    """Two CiA 402 drives on one CAN bus and a Net F/T, as one rig.

    ``bus`` is a python-can bus to use instead of the rig file's (the bench's virtual
    bus); ``sensor_address`` overrides the rig file's sensor address (the bench's
    simulated sensor on 127.0.0.1); ``answer_wait_s`` how long a read waits for the
    drives' answers to the last SYNC (default half a period).
    """

    def __init__(
        self,
        rig: RigFile,
        *,
        bus: can.BusABC | None = None,
        sensor_address: tuple[str, int] | None = None,
        answer_wait_s: float | None = None,
    ) -> None:
        self.rig = rig
        self.bus = DriveBus(rig, bus)
        fs = rig.force_sensor
        address, port = sensor_address or (fs.address, fs.port)
        self.sensor = NetFT(address, port, stale_ticks=fs.stale_ticks)
        self.state = Lifecycle.UNCONFIGURED
        self.fault: str = ""  # the latched fault in words ("" when none)
        self.fault_code: int | None = None  # the drive's error code of the latched fault
        self.history: list[str] = []  # every fault of this process, oldest first
        self._reported = False
        self._want_on = False
        self._fault_reset = [False] * len(rig.axes)
        self._pending_sync = False
        self._t0 = 0.0
        self._rated = [a.rated_current for a in rig.axes]
        self._max = [cia402.max_torque_permille(rig, i) for i in range(len(rig.axes))]
        self._timeout = rig.can.drive_timeout_ms / 1000.0
        # the longest a read waits for the drives' TPDOs: half a period on a rig (they come
        # within a few hundred µs); the bench waits longer for its simulated drives, so a
        # loaded machine slows the loop (overruns) instead of delaying the feedback
        self._answer_s = answer_wait_s if answer_wait_s is not None else 0.5 / rig.rate_hz
        self._velocity = np.zeros(2)
        self._status: list[tuple[int, int, int, int]] = []
        self._known: list[int] = []  # counts read at homing, until the first TPDOs arrive
        self._lock = threading.Lock()
        self.transitions: list[tuple[str, str]] = []  # (from, to) of the lifecycle

    # ------------------------------------------------------------------ lifecycle

    def _to(self, state: Lifecycle) -> None:
        if state is not self.state:
            self.transitions.append((self.state.value, state.value))
            self.state = state

    def configure(self) -> None:
        """Find the devices and write their parameters (blocking; before the loop)."""
        if self.state is not Lifecycle.UNCONFIGURED:
            raise NotReady(f"rig {self.rig.rig.id} is already {self.state.value}")
        self.bus.connect()
        self.bus.configure()
        fs = self.rig.force_sensor
        try:
            self.sensor.open()
            self.sensor.start()
            self.sensor.wait_first(timeout=1.0)
            if fs.bias_at_start:
                self.sensor.bias()
        except (OSError, StaleForce) as exc:
            raise DriveError(f"force sensor at {fs.address}:{fs.port}: {exc}") from None
        self._t0 = time.time()
        self._to(Lifecycle.CONFIGURED)

    def home(self, run: bool = False) -> None:
        """Know where the joints are: ``absolute`` checks every joint inside its limits with
        the stored offsets; ``cia402`` runs the drives' homing when ``run`` (the robot
        moves) and otherwise requires that they report homing attained since power-on."""
        if self.state is Lifecycle.UNCONFIGURED:
            raise NotReady(f"rig {self.rig.rig.id} is not configured")
        rig = self.rig
        if rig.homing.method == "cia402":
            for drive in self.bus.drives:
                if run:
                    drive.home()
                elif not drive.homed():
                    raise NotReady(
                        f"rig {rig.rig.id} is not homed: {drive.label} reports no homing since "
                        "power-on; run with --home, the robot held clear"
                    )
        self._known = []
        for drive in self.bus.drives:
            axis = drive.axis
            counts = drive.position_sdo()
            self._known.append(counts)
            q = (counts - axis.offset) / axis.counts_per_joint_unit
            lo, hi = axis.limits
            if not lo <= q <= hi:
                raise NotReady(
                    f"rig {rig.rig.id} is not calibrated: {drive.label} reads {q:.4f} "
                    f"{'rad' if rig.kinematics == 'two-link' else 'm'}, outside its limits "
                    f"[{lo:g}, {hi:g}]; check its offset ({axis.offset} counts) and direction"
                )
        self._to(Lifecycle.HOMED)

    def shutdown(self) -> None:
        """Power off, NMT pre-operational, release the bus and the sensor."""
        self._want_on = False
        self.bus.close()
        self.sensor.close()
        self._to(Lifecycle.UNCONFIGURED)

    # ------------------------------------------------------------------ RigDriver

    def set_power(self, on: bool) -> None:
        with self._lock:
            if on:
                if self.state not in (Lifecycle.HOMED, Lifecycle.ACTIVE, Lifecycle.ERROR):
                    raise NotReady(
                        f"rig {self.rig.rig.id} is {self.state.value}, not homed: "
                        "it cannot be powered"
                    )
                if self.state is Lifecycle.ERROR:  # the therapist's Reset: a fault reset
                    self._fault_reset = [True] * len(self.bus.drives)
                    for drive in self.bus.drives:
                        drive.emcy = None
                    self.fault, self.fault_code, self._reported = "", None, False
                self._want_on = True
                self.sensor.armed = True
                self._to(Lifecycle.ACTIVE)
                return
            self._want_on = False
            status = self._status
            for i, drive in enumerate(self.bus.drives):
                drive.target = 0
                state = cia402.power_state(status[i][0]) if status else "SWITCH ON DISABLED"
                drive.controlword = cia402.next_controlword(state, False, False)
            if self.state is Lifecycle.ACTIVE:
                self._to(Lifecycle.HOMED)
            if not self.bus.connected:
                return
            if self._pending_sync:  # in the loop, this tick's exchange not yet sent
                self._pending_sync = False
                self.bus.exchange()
            elif time.monotonic() - self.bus.last_sync > 2.0 * self.bus.period:
                self.bus.exchange()  # no loop is sending SYNC (the watchdog, a shutdown)
            else:
                self.bus.send_rpdos()  # applied at the next SYNC of this loop

    def _latch(self, fault: str, code: int | None) -> None:
        if not self.fault:
            self.fault, self.fault_code = fault, code
            self.history.append(fault)
            self._reported = False
        self._to(Lifecycle.ERROR)

    def read_raw(self) -> tuple[float, NDArray[np.int64], NDArray[np.float64]]:
        """The drives' last TPDOs and the newest force record. A new device fault is raised
        once as :class:`RigFault` (the runtime latches it, torque off); later reads return
        the readings while it stays latched."""
        self._pending_sync = True
        bus = self.bus
        bus.wait_answers(self._answer_s)
        stamp, motion, status = bus.latest()
        self._status = status
        now = time.time()
        if self.state in (Lifecycle.ACTIVE, Lifecycle.ERROR, Lifecycle.HOMED):
            for i, drive in enumerate(bus.drives):
                emcy = drive.emcy
                sw, _mode, _torque, code = status[i]
                if emcy is not None:
                    self._latch(str(DriveFault(i, drive.axis.name, emcy.code, "EMCY")), emcy.code)
                elif sw & cia402.SW_FAULT and not self._fault_reset[i]:
                    self._latch(str(DriveFault(i, drive.axis.name, code, "statusword")), code)
            for i, age in enumerate(bus.heartbeat_age(now)):
                if age > self._timeout:
                    drive = bus.drives[i]
                    self._latch(
                        f"{DriveFault(i, drive.axis.name, 0, 'heartbeat')} "
                        f"({age * 1000:.0f} ms without one)",
                        None,
                    )
        force: ForceSample | None
        try:
            force = self.sensor.read()
        except StaleForce as exc:
            self._latch(f"force sensor: {exc}", None)
            force = self.sensor.latest  # kept only for the record: torque is off
        if self.fault and not self._reported:
            self._reported = True
            raise RigFault(self.fault, self.fault_code)
        if not stamp and self._known:  # no TPDO yet: where homing found the joints, at rest
            motion = [(c, 0) for c in self._known]
        self._velocity = np.array([float(motion[0][1]), float(motion[1][1])])
        counts = np.array([motion[0][0], motion[1][0]], dtype=np.int64)
        channels = np.asarray(force.counts if force is not None else (0,) * 6, dtype=float)
        return (stamp - self._t0 if stamp else 0.0), counts, channels

    def velocity_raw(self) -> NDArray[np.float64]:
        return self._velocity

    def write_current(self, amps: NDArray[np.float64]) -> None:
        """Target torques (‰ of rated) and each drive's next controlword, sent with the
        SYNC once per tick (a second write in the same tick only updates the targets)."""
        status = self._status
        for i, drive in enumerate(self.bus.drives):
            a = float(amps[i])
            permille = round(a / self._rated[i] * 1000.0) if math.isfinite(a) else 0
            limit = self._max[i]
            state = cia402.power_state(status[i][0]) if status else "SWITCH ON DISABLED"
            want = self._want_on and not self.fault
            if not self._fault_reset[i]:
                cw = cia402.next_controlword(state, want, False)
            elif state == "FAULT":  # a fault reset is a rising edge of bit 7: 0, then 0x80
                reset = drive.controlword != cia402.CW_FAULT_RESET
                cw = cia402.CW_FAULT_RESET if reset else cia402.CW_DISABLE_VOLTAGE
            elif state == "FAULT REACTION ACTIVE":  # the drive brakes first; reset after
                cw = cia402.CW_DISABLE_VOLTAGE
            else:
                self._fault_reset[i] = False
                cw = cia402.next_controlword(state, want, False)
            drive.controlword = cw
            on = state == "OPERATION ENABLED" and want
            drive.target = max(-limit, min(limit, permille)) if on else 0
        if self._pending_sync:
            self._pending_sync = False
            self.bus.exchange()


def calibration(rig: RigFile) -> HardwareCalibration:
    """The runtime's unit conversions from the rig file: signed counts per joint unit and
    offsets, joint torque per motor ampere, the sensor's counts to newtons in its mounting
    frame, its bias."""
    fs = rig.force_sensor
    m = fs.mounting
    a = math.radians(m.rotation_deg)
    c, s = math.cos(a), math.sin(a)
    k = 1.0 / fs.counts_per_force
    force = ((c * k, -s * k, 0.0, 0.0, 0.0, 0.0), (s * k, c * k, 0.0, 0.0, 0.0, 0.0))
    bias = (c * m.bias[0] - s * m.bias[1], s * m.bias[0] + c * m.bias[1])
    x, y = rig.axes
    return HardwareCalibration(
        counts_per_rad=(x.counts_per_joint_unit, y.counts_per_joint_unit),
        force_matrix=force,
        torque_constant=(x.joint_torque_per_amp, y.joint_torque_per_amp),
        offset_counts=(float(x.offset), float(y.offset)),
        force_frame=m.frame,
        force_bias=bias,
    )


def arm_params(rig: RigFile) -> TwoLinkParams | XYParams:
    """The nominal arm the law starts from: a 2-link arm, or an XY gantry whose axes are
    calibrated in metres of the hand (``S = I``, the hand at the origin at ``q = 0``)."""
    d = rig.dynamics
    if isinstance(d, XYDynamics):
        return XYParams(
            mass_x=d.mass_x, mass_y=d.mass_y, viscous_x=d.viscous_x, viscous_y=d.viscous_y
        )
    assert isinstance(d, TwoLinkDynamics)
    return TwoLinkParams(
        l1=d.l1,
        l2=d.l2,
        m1=d.m1,
        m2=d.m2,
        lc1=d.lc1,
        lc2=d.lc2,
        I1=d.I1,
        I2=d.I2,
        gravity=d.gravity,
    )


def hardware_rig(driver: CanopenRigDriver) -> HardwareRig:
    """The runtime's rig over this driver (configure and home the driver first)."""
    rig = driver.rig
    return HardwareRig(driver, calibration(rig), arm_params(rig), workspace=rig.workspace_box())
