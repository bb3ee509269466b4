"""The hardware-in-the-loop bench: the rig's devices simulated below the real stack.

Simulated CiA 402 drives (:class:`~controller.hardware.twin.drive.SimDrive`) on a python-can
virtual bus and a simulated Net F/T (:class:`~controller.hardware.twin.netft.SimNetFT`) on
127.0.0.1, whose encoders, velocities and forces come from the product's own RK4 plant and
simulated patients (:class:`~controller.runtime.rig.SimulatedRig`). The controller opens
the same bus channel and the sensor's address and cannot tell them from hardware.

Each SYNC (on the bench's own canopen notifier thread, not the control loop's): the drives
take their RPDO, the plant steps one period with the torques the drives apply, the drives
answer with their TPDOs and the sensor sends a record. A monitor thread runs the drives'
heartbeat consumers and, when no SYNC comes (a frozen controller) and a drive is no longer
operation enabled (its fault reaction), keeps the physics going so the drives' own fault
reaction is seen to stop the robot; while they are enabled the plant steps only on SYNC
(a loaded desktop's stall of the loop is a pause of the bench's time, not a drift).
"""

from __future__ import annotations

import contextlib
import copy
import math
import threading
import time
import uuid
from dataclasses import replace

import can
import canopen
import numpy as np
from can.interfaces.virtual import VirtualBus

from controller.hardware.rigfile import RigFile
from controller.hardware.twin.drive import SimDrive
from controller.hardware.twin.netft import SimNetFT
from controller.hardware.twin.udpcan import UdpCanBus
from controller.paths.trajectories import Trajectory, build_trajectory
from controller.protocol.messages import Exercise
from controller.runtime.rig import RigReading, SimulatedRig, SimulatedXYRig
from controller.sim import patients as pt
from controller.sim.gantry import TRUE_GANTRY, GantryPlant
from controller.sim.plant import PlantParams
from controller.sim.scenarios import TRUE_ARM

#: EMCY code of a lost heartbeat (CiA 301: life guard / heartbeat error)
HEARTBEAT_ERROR = 0x8130


#: The bench's true gantry: the simulator's (heavier, stiffer than the file's nominal),
#: its axes calibrated in metres of the hand as a rig file's are (the hand at ``q``).
BENCH_GANTRY = GantryPlant(arm=replace(TRUE_GANTRY, origin=(0.0, 0.0)))


def _plant(
    rig: RigFile,
    plant: PlantParams | None,
    patient: pt.PatientModel,
    path: Trajectory,
    dt: float,
    seed: int,
) -> SimulatedRig:
    """The bench's physics for ``rig``'s kinematics: the 2-link simulator's true arm
    (``plant`` when given) or the simulated gantry (:data:`BENCH_GANTRY`)."""
    if rig.kinematics == "xy":
        box = rig.workspace_box()
        assert box is not None
        return SimulatedXYRig(BENCH_GANTRY, patient, path, workspace=box, dt=dt, seed=seed)
    return SimulatedRig(plant or PlantParams(arm=TRUE_ARM), patient, path, dt=dt, seed=seed)


class BenchBus(VirtualBus):
    """python-can's virtual bus, handing each frame to the other ends as one shallow copy
    with its own data instead of a deep copy per receiver (a third of a send's cost;
    canopen never changes a received frame, but a sender reuses its PDO's buffer)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        frame = copy.copy(msg)
        frame.data = bytearray(msg.data)
        frame.timestamp = time.time()
        frame.channel = self.channel_id
        frame.is_rx = True
        for bus_queue in self.channel:
            if bus_queue is not self.queue:
                bus_queue.put(frame, block=True, timeout=timeout)


class HilBench:
    """The simulated devices of ``rig`` on virtual bus ``channel`` (a fresh name by
    default), with the named simulated patient. Give :attr:`controller_bus` and
    :attr:`sensor_address` to the controller's driver. With ``bus`` the drives are on that
    bus instead (the bench in its own process, :mod:`~controller.hardware.twin.host`) and
    there is no :attr:`controller_bus`."""

    def __init__(
        self,
        rig: RigFile,
        *,
        patient: str = "passive",
        seed: int = 0,
        exercise: Exercise | None = None,
        channel: str | None = None,
        plant: PlantParams | None = None,
        bus: UdpCanBus | None = None,
    ) -> None:
        self.rig = rig
        self.channel = channel or f"hil-{rig.rig.id}-{uuid.uuid4().hex[:8]}"
        self.period = 1.0 / rig.rate_hz
        self.bus: BenchBus | UdpCanBus
        self.controller_bus: BenchBus | None
        if bus is None:  # the controller in this interpreter, on the virtual bus
            self.bus = BenchBus(channel=self.channel)
            self.controller_bus = BenchBus(channel=self.channel)
        else:  # the bench in a process of its own (host.py): the controller is elsewhere
            self.bus, self.controller_bus = bus, None
        self.network = canopen.Network(self.bus)
        self.network.connect()
        self.drives = [SimDrive(self.network, rig, i) for i in range(len(rig.axes))]
        self.sensor = SimNetFT()
        self.sensor_address = self.sensor.address
        path = build_trajectory(exercise or Exercise())
        self.plant = _plant(rig, plant, pt.make_patient(patient), path, self.period, seed)
        self.plant.enable()  # the drives decide the torque; the plant applies what it gets
        scratch = _plant(rig, plant, self.plant.patient, path, self.period, 0)
        scratch.read()
        scratch.write(np.zeros(2))  # load the compiled step before the first SYNC needs it
        self._lock = threading.Lock()
        self._reading: RigReading = self.plant.read()
        self.tau = np.zeros(2)
        self.steps = 0
        self.free_steps = 0  # plant steps taken with no SYNC (the controller silent)
        self.sync_times: list[float] = []
        self.last_sync = 0.0
        self.last_beat: float | None = None
        self.beats = 0
        self.beat_delay = 0.0  # s, the longest a heartbeat waited for the bench's thread
        for drive in self.drives:
            if drive.incremental:  # an incremental encoder reads 0 at power-on
                q = float(self._reading.q[drive.i])
                drive.encoder_shift = -(
                    drive.axis.offset + round(q * drive.axis.counts_per_joint_unit)
                )
        self._sense()
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0x700 + rig.can.controller_node_id, self._on_heartbeat)
        for drive in self.drives:  # power-on: boot-up, pre-operational
            drive.node.nmt.state = "PRE-OPERATIONAL"
        self._halt = threading.Event()
        self._monitor = threading.Thread(target=self._watch, name="hil-drives", daemon=True)
        self._monitor.start()

    # ------------------------------------------------------------------ the devices

    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.last_beat = timestamp
        self.beats += 1
        self.beat_delay = max(self.beat_delay, time.time() - timestamp)

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self.sync_times.append(timestamp)
            self.last_sync = time.monotonic()
            for drive in self.drives:
                drive.take_rpdo()
            self._step()
        for drive in self.drives:
            drive.send_tpdos()

    def _step(self) -> None:
        """One plant period with the torques the drives apply now (lock held)."""
        qd = self._reading.qd
        self.tau = np.array([d.torque_command(float(qd[d.i])) for d in self.drives])
        self.plant.write(self.tau)
        self._reading = self.plant.read()
        self.steps += 1
        self._sense()

    def _sense(self) -> None:
        r = self._reading
        for drive in self.drives:
            drive.sense(float(r.q[drive.i]), float(r.qd[drive.i]), float(self.tau[drive.i]))
        fs = self.rig.force_sensor
        m = fs.mounting
        angle = (float(r.q[0] + r.q[1]) if m.frame == "link2" else 0.0) + math.radians(
            m.rotation_deg
        )
        c, s = math.cos(angle), math.sin(angle)
        fx, fy = float(r.f_h[0]), float(r.f_h[1])
        local = (c * fx + s * fy + m.bias[0], -s * fx + c * fy + m.bias[1])
        k = fs.counts_per_force
        self.sensor.update((round(local[0] * k), round(local[1] * k), 0, 0, 0, 0))

    def _watch(self) -> None:
        """The drives' heartbeat consumers, and the physics while no SYNC comes."""
        while not self._halt.wait(0.002):
            now = time.time()
            beat = self.last_beat
            # A heartbeat is judged on the bus's own time line: while frames still wait for
            # the bench's thread (the bench lagging, not the controller), none is missing.
            caught_up = (
                not self.bus.pending()
                if isinstance(self.bus, UdpCanBus)
                else self.bus.queue.empty()
            )
            for drive in self.drives:
                consumer = drive.consumer
                if (
                    consumer is not None
                    and beat is not None
                    and caught_up
                    and drive.node.nmt.state == "OPERATIONAL"
                    and consumer[0] == self.rig.can.controller_node_id
                    and now - beat > consumer[1]
                    and drive.state not in ("FAULT", "FAULT REACTION ACTIVE")
                ):
                    drive.fault(HEARTBEAT_ERROR)
            reacting = any(d.state != "OPERATION ENABLED" for d in self.drives)
            silent = time.monotonic() - self.last_sync > 200.0 * self.period
            if self.steps and silent and reacting:
                with self._lock:
                    for _ in range(2):  # about real time at the monitor's rate
                        self._step()
                        self.free_steps += 1

    # ------------------------------------------------------------------ test handles

    def hand(self) -> np.ndarray:
        """True hand position, m."""
        return self.plant.hand()

    def speed(self) -> float:
        """True joint speed norm, rad/s."""
        return float(np.hypot(*self._reading.qd))

    def sync_jitter_us(self) -> dict[str, float]:
        """SYNC period statistics (µs) as received on the bench's bus."""
        t = np.diff(np.asarray(self.sync_times[-20000:]))
        if t.size < 2:
            return {
                "sync_period_mean_us": 0.0,
                "sync_jitter_p50_us": 0.0,
                "sync_jitter_p99_us": 0.0,
            }
        dev = np.sort(np.abs(t - self.period)) * 1e6
        return {
            "sync_period_mean_us": float(t.mean() * 1e6),
            "sync_jitter_p50_us": float(dev[round(0.5 * (dev.size - 1))]),
            "sync_jitter_p99_us": float(dev[round(0.99 * (dev.size - 1))]),
            "sync_jitter_max_us": float(dev[-1]),
        }

    def close(self) -> None:
        self._halt.set()
        self._monitor.join(timeout=1.0)
        for drive in self.drives:
            with contextlib.suppress(Exception):
                drive.node.nmt.stop_heartbeat()
        with contextlib.suppress(Exception):
            self.network.disconnect()
        if self.controller_bus is not None:
            with contextlib.suppress(Exception):
                self.controller_bus.shutdown()
        self.sensor.close()

    def __enter__(self) -> HilBench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
