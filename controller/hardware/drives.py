"""The rig's CiA 402 drives on CANopen (``canopen`` over ``python-can``).

At configure (before the loop, blocking SDO is fine): NMT pre-operational, each drive
identified (device type 0x1000 must be CiA 402), written its configuration
(:func:`controller.hardware.cia402.configuration`: CST mode, rated current, torque limit,
quick stop and fault reaction, heartbeat producer and consumer) and its PDOs mapped through
canopen's PDO maps, then NMT operational and its first heartbeat awaited.

Each tick (on the loop thread, no blocking call): :meth:`DriveBus.latest` reads the TPDOs
the drives sent on the last SYNC, :meth:`DriveBus.exchange` sends one RPDO per drive
(controlword, mode, target torque) and then the SYNC, and the controller's NMT heartbeat
every ``heartbeat_ms``. The heartbeat comes from the loop itself, not from a timer thread:
a frozen loop stops it, and the drives' heartbeat consumers (0x1016) stop the robot on
their own. Drive heartbeats are watched (a silent drive faults the rig) and EMCY messages
latch a fault that keeps the drive's error code.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any

import can
import canopen
from canopen.emcy import EmcyError
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from controller.hardware import cia402
from controller.hardware.rigfile import RigFile

#: NMT heartbeat state byte of an operational node (CiA 301)
NMT_OPERATIONAL = 0x05


class DriveError(RuntimeError):
    """A drive could not be configured or reported a fault (message in words)."""


@dataclass
class DriveFault:
    """A latched drive fault: which axis, its error code (0x603F / EMCY) and the words."""

    axis: int
    name: str
    code: int
    source: str  # "EMCY", "statusword", "heartbeat"

    def __str__(self) -> str:
        if self.source == "heartbeat":
            return f"drive {self.axis + 1} ({self.name}): heartbeat lost"
        return (
            f"drive {self.axis + 1} ({self.name}): {self.source} {cia402.error_in_words(self.code)}"
        )


class Drive:
    """One CiA 402 drive seen from the controller: a canopen RemoteNode and its PDO maps."""

    def __init__(self, network: canopen.Network, rig: RigFile, i: int) -> None:
        self.i = i
        self.axis = rig.axes[i]
        self.rig = rig
        self.node = canopen.RemoteNode(self.axis.node_id, str(rig.eds_path(self.axis)))
        network.add_node(self.node)
        self.node.emcy.add_callback(self._on_emcy)
        self.controlword = cia402.CW_DISABLE_VOLTAGE
        self.mode = cia402.MODE_CST
        self.target = 0  # ‰ of rated torque
        self.emcy: EmcyError | None = None
        self._rpdo: Any = None
        self._tpdo1: Any = None
        self._tpdo2: Any = None

    @property
    def label(self) -> str:
        return f"drive {self.i + 1} ({self.axis.name}, node {self.axis.node_id})"

    def _on_emcy(self, error: EmcyError) -> None:  # canopen's notifier thread
        if error.code & 0xFF00:  # an error reset (0x00xx) clears nothing we latched
            self.emcy = error

    def configure(self) -> None:
        """Identify, write the configuration, map the PDOs (SDO; the node pre-operational)."""
        sdo = self.node.sdo
        try:
            device_type = int(sdo[0x1000].raw)
        except SdoCommunicationError:
            raise DriveError(
                f"{self.label} does not answer (SDO timeout): check the wiring, the node id "
                f"and the bitrate ({self.rig.can.bitrate} bit/s)"
            ) from None
        if device_type & 0xFFFF != 402:
            raise DriveError(
                f"{self.label} is not a CiA 402 drive (device type 0x{device_type:08X})"
            )
        for write in cia402.configuration(self.rig, self.i):
            try:
                entry = sdo[write.index]
                target = entry[write.subindex] if write.subindex else entry
                target.raw = write.value
            except (SdoAbortedError, SdoCommunicationError, KeyError) as exc:
                raise DriveError(f"{self.label} refused {write}: {exc}") from None
        self._map_pdos()

    def _map_pdos(self) -> None:
        """The CST exchange of :data:`cia402.RPDO_LAYOUT` / :data:`cia402.TPDO_LAYOUT`,
        synchronous (transmission type 1: applied / sent on every SYNC)."""
        node = self.node
        node.rpdo.read(from_od=True)
        node.tpdo.read(from_od=True)
        for maps, layout in ((node.rpdo, cia402.RPDO_LAYOUT), (node.tpdo, cia402.TPDO_LAYOUT)):
            used = {number for number, _ in layout}
            for number, fields in layout:
                pdo = maps[number]
                pdo.clear()
                for index, _name, bits in fields:
                    pdo.add_variable(index, 0, bits)
                pdo.trans_type = 1
                pdo.enabled = True
                pdo.save()
            for number in list(maps):
                if number not in used:
                    maps[number].enabled = False
                    maps[number].save()
        self._rpdo = node.rpdo[1]
        self._tpdo1 = node.tpdo[1]
        self._tpdo2 = node.tpdo[2]

    def position_sdo(self) -> int:
        """Position actual value by SDO (counts), for calibration checks before the loop."""
        return int(self.node.sdo[0x6064].raw)

    def statusword_sdo(self) -> int:
        return int(self.node.sdo[0x6041].raw)

    def home(self, timeout: float = 10.0) -> None:
        """Run the drive's own homing (mode 6, method 0x6098) by SDO; blocks until homing
        is attained or ``timeout`` s (the robot moves: the engineer asked for it)."""
        sdo = self.node.sdo
        sdo[0x6060].raw = cia402.MODE_HOMING
        for cw in (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION):
            sdo[0x6040].raw = cw
        sdo[0x6040].raw = cia402.CW_HOMING_START
        end = time.monotonic() + timeout
        while True:
            sw = int(sdo[0x6041].raw)
            if sw & cia402.SW_HOMING_ERROR:
                raise DriveError(f"{self.label}: homing error (statusword 0x{sw:04X})")
            if sw & cia402.SW_HOMING_ATTAINED:
                break
            if time.monotonic() > end:
                raise DriveError(f"{self.label}: homing not attained within {timeout:g} s")
            time.sleep(0.01)
        sdo[0x6040].raw = cia402.CW_SHUTDOWN
        sdo[0x6060].raw = cia402.MODE_CST

    def homed(self) -> bool:
        """Whether the drive reports homing attained since power-on (statusword bit 12 in
        homing mode, read by SDO without enabling: nothing moves)."""
        sdo = self.node.sdo
        sdo[0x6060].raw = cia402.MODE_HOMING
        try:
            return bool(int(sdo[0x6041].raw) & cia402.SW_HOMING_ATTAINED)
        finally:
            sdo[0x6060].raw = cia402.MODE_CST


class DriveBus:
    """The drives of a rig on one CAN bus, and the controller's side of the exchange.

    ``bus`` is a python-can bus to use (the HIL bench passes a virtual one); otherwise
    one is opened from the rig file's interface, channel and bitrate.
    """

    def __init__(self, rig: RigFile, bus: can.BusABC | None = None) -> None:
        self.rig = rig
        self.network = canopen.Network(bus)
        self._own_bus = bus is None
        self.drives: list[Drive] = []
        self.period = 1.0 / rig.rate_hz
        self._beat_s = rig.can.heartbeat_ms * 1e-3
        self._last_beat = -math.inf  # monotonic s of the controller's last heartbeat
        self.last_sync = -1.0  # monotonic s of the last SYNC sent
        self.last_sync_wall = 0.0  # the same as a time.time() stamp (frames carry those)
        self.waited = 0  # reads that waited for the drives' answers
        self.late = 0  # reads whose answers had not come within the wait
        self.syncs = 0
        self._lock = threading.Lock()
        self._answered = threading.Event()  # every TPDO of the last SYNC is in
        self.connected = False

    def connect(self) -> None:
        can_conf = self.rig.can
        try:
            if self._own_bus:
                self.network.connect(
                    interface=can_conf.interface, channel=can_conf.channel, bitrate=can_conf.bitrate
                )
            else:
                self.network.connect()
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriveError(
                f"CAN interface {can_conf.interface!r} channel {can_conf.channel!r} cannot be "
                f"opened ({type(exc).__name__}: {exc})"
            ) from None
        self.connected = True
        self.drives = [Drive(self.network, self.rig, i) for i in range(len(self.rig.axes))]

    def configure(self) -> None:
        """NMT pre-operational, SDO configuration and PDO mapping, NMT operational, and a
        heartbeat from every drive."""
        for drive in self.drives:
            drive.node.nmt.state = "PRE-OPERATIONAL"
        for drive in self.drives:
            drive.configure()
            drive._tpdo1.add_callback(self._on_tpdo)
            drive._tpdo2.add_callback(self._on_tpdo)
        for drive in self.drives:
            drive.node.nmt.state = "OPERATIONAL"
        timeout = 3.0 * self.rig.can.drive_heartbeat_ms / 1000.0 + 0.5
        for drive in self.drives:
            try:
                drive.node.nmt.wait_for_heartbeat(timeout)
            except canopen.nmt.NmtError:
                raise DriveError(
                    f"{drive.label} sends no heartbeat within {timeout:.2f} s of configuration"
                ) from None
        # the controller's own heartbeat starts with the loop's first exchange: the drives'
        # consumers arm on the first one they receive

    # ------------------------------------------------------------------ the loop's side

    def latest(self) -> tuple[float, list[tuple[int, int]], list[tuple[int, int, int, int]]]:
        """``(stamp, [(position, velocity)], [(statusword, mode, torque, error)])`` from the
        TPDOs of the last SYNC; the stamp is the newest TPDO1 reception (s)."""
        stamp = 0.0
        motion = []
        status = []
        for d in self.drives:
            t1, t2 = d._tpdo1, d._tpdo2
            motion.append(struct.unpack_from(cia402.TPDO1_FORMAT, t1.data))
            status.append(struct.unpack_from(cia402.TPDO2_FORMAT, t2.data))
            if t1.timestamp is not None and t1.timestamp > stamp:
                stamp = t1.timestamp
        return stamp, motion, status

    def _answers_in(self, since: float) -> bool:
        return all(
            (d._tpdo1.timestamp or 0.0) >= since and (d._tpdo2.timestamp or 0.0) >= since
            for d in self.drives
        )

    def _on_tpdo(self, _pdo: object) -> None:  # canopen's notifier thread
        since = self.last_sync_wall
        if since and self._answers_in(since):
            self._answered.set()

    def wait_answers(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s, asleep: the notifier thread wakes it) until every
        drive has answered the last SYNC with both TPDOs: the cycle is SYNC, answers,
        compute, RPDO. On a rig they come within a few hundred µs; False when they did not
        come."""
        since = self.last_sync_wall
        if not since or self._answers_in(since):
            return True
        self._answered.wait(timeout)
        if self._answers_in(since):
            self.waited += 1
            return True
        self.late += 1
        return False

    def received(self) -> bool:
        """Every drive has sent both TPDOs at least once."""
        return all(
            d._tpdo1.timestamp is not None and d._tpdo2.timestamp is not None for d in self.drives
        )

    def send_rpdos(self) -> None:
        for d in self.drives:
            rpdo = d._rpdo
            rpdo.data[:] = struct.pack(
                cia402.RPDO1_FORMAT, d.controlword, d.mode, d.target & 0xFFFF
            )
            rpdo.transmit()

    def exchange(self) -> None:
        """One tick's output: an RPDO per drive, then the SYNC (the drives apply the RPDO
        and answer with their TPDOs), and the controller's heartbeat when due."""
        with self._lock:
            self.send_rpdos()
            self.last_sync_wall = time.time()
            self._answered.clear()
            self.network.sync.transmit()
            self.last_sync = now = time.monotonic()
            self.syncs += 1
            if now - self._last_beat >= self._beat_s:  # every heartbeat_ms, from the loop
                self._last_beat = now
                self.beat()

    def beat(self) -> None:
        """The controller's NMT heartbeat (node ``controller_node_id``, state operational),
        through canopen's network like its SYNC producer."""
        self.network.send_message(0x700 + self.rig.can.controller_node_id, bytes([NMT_OPERATIONAL]))

    def heartbeat_age(self, now: float) -> list[float]:
        """Seconds since each drive's last heartbeat (message time stamps, ``time.time``);
        zeros while frames still wait in the interface's receive queue (one python-can
        keeps in the process, as the virtual bus does): this process lagging, not a drive."""
        bus = self.network.bus
        queue = getattr(bus, "queue", None)
        if queue is not None and hasattr(queue, "empty") and not queue.empty():
            return [0.0] * len(self.drives)
        pending = getattr(bus, "pending", None)  # the bench's UDP bus: its socket's backlog
        if callable(pending) and pending():
            return [0.0] * len(self.drives)
        return [now - (d.node.nmt.timestamp or 0.0) for d in self.drives]

    def close(self) -> None:
        if not self.connected:
            return
        self.connected = False
        with contextlib.suppress(Exception):
            for d in self.drives:
                d.controlword, d.target = cia402.CW_DISABLE_VOLTAGE, 0
            self.send_rpdos()
            self.network.sync.transmit()
        with contextlib.suppress(Exception):
            self.network.nmt.state = "PRE-OPERATIONAL"
        if self._own_bus:
            self.network.disconnect()
        else:  # the bench owns the bus; stop only our notifier
            if self.network.notifier is not None:
                self.network.notifier.stop(1.0)
