"""A simulated CiA 402 drive: a canopen ``LocalNode`` with the drive's own EDS, its power
state machine, cyclic synchronous torque, homing, quick stop and fault reactions, EMCY and
a heartbeat consumer (0x1016), on the bench's side of python-can's virtual bus.

Configured by the controller exactly like a real drive (SDO downloads, PDO mapping through
canopen, NMT); its encoder, velocity and torque come from the bench's plant.
"""

from __future__ import annotations

import contextlib
import struct
import threading
import time
from typing import Any

import canopen

from controller.hardware import cia402
from controller.hardware.rigfile import RigFile

#: Error register bits sent with EMCY (CiA 301): generic, current, communication.
REGISTER = {0x2: 0x03, 0x8: 0x11}


class SimDrive:
    """One simulated drive of axis ``i`` of ``rig`` (node id, EDS and calibration from it).

    ``encoder_shift`` counts are added to what the encoder reports: 0 for a calibrated
    absolute encoder; an incremental encoder after power-on (``homing = "cia402"``) reads
    0 at power-on until homed.
    """

    def __init__(self, network: canopen.Network, rig: RigFile, i: int) -> None:
        self.i = i
        self.rig = rig
        self.axis = rig.axes[i]
        self.node = canopen.LocalNode(self.axis.node_id, str(rig.eds_path(self.axis)))
        network.add_node(self.node)
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        network.subscribe(0, self._on_nmt)  # after the node's own NMT handler
        self.lock = threading.RLock()
        self.state = "SWITCH ON DISABLED"
        self.mode = 0
        self.controlword = 0
        self.target = 0  # ‰, as last received
        self.error = 0
        self.homed = rig.homing.method == "absolute"
        self.encoder_shift = 0
        self.incremental = rig.homing.method == "cia402"
        self.q = 0.0  # the joint's true position, rad or m
        self.counts = 0
        self.velocity = 0
        self.torque_actual = 0  # ‰
        self.consumer: tuple[int, float] | None = None  # (producer node id, timeout s)
        self.faults: list[tuple[float, int]] = []  # (time.time(), error code)
        self.received: list[int] = []  # ‰ applied on each SYNC while operation enabled
        #: parameters the drive acts on, from its EDS defaults and the controller's writes
        self.params = {
            index: int(self.node.object_dictionary.get_variable(index).default or 0)  # type: ignore[union-attr]
            for index in (0x605A, 0x605E, 0x6072, 0x607C, 0x6098)
        }
        self._rpdo: Any = None
        self._tpdo1: Any = None
        self._tpdo2: Any = None
        self.mapped = False

    # ------------------------------------------------------------------ object dictionary

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        with self.lock:
            if index == 0x6040:
                self.apply_controlword(int(value))
            elif index == 0x6060:
                self.mode = int(value)
            elif index in self.params:
                self.params[index] = int(value)
            elif index == 0x1016 and subindex == 1:
                producer, ms = (int(value) >> 16) & 0x7F, int(value) & 0xFFFF
                self.consumer = (producer, ms / 1000.0) if ms else None

    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        with self.lock:
            if index == 0x6041:
                return self.statusword()
            if index == 0x6064:
                return self.counts
            if index == 0x606C:
                return self.velocity
            if index == 0x6061:
                return self.mode
            if index == 0x603F:
                return self.error
            if index == 0x6077:
                return self.torque_actual
        return None

    def _value(self, index: int, default: int) -> int:
        return self.params.get(index, default)

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.node.nmt.state == "OPERATIONAL" and not self.mapped:
            self.node.rpdo.read(from_od=False)
            self.node.tpdo.read(from_od=False)
            self._rpdo, self._tpdo1, self._tpdo2 = (
                self.node.rpdo[1],
                self.node.tpdo[1],
                self.node.tpdo[2],
            )
            layout = [
                [(v.index, v.length) for v in pdo.map]
                for pdo in (self._rpdo, self._tpdo1, self._tpdo2)
            ]
            expected = [
                [(index, bits) for index, _, bits in fields]
                for _, fields in (*cia402.RPDO_LAYOUT, *cia402.TPDO_LAYOUT)
            ]
            if layout != expected:  # this twin speaks the driver's mapping only
                self.fault(0x6320)  # parameter error
            self.mapped = True
        elif self.node.nmt.state != "OPERATIONAL":
            self.mapped = False

    # ------------------------------------------------------------------ CiA 402

    def statusword(self) -> int:
        sw = cia402.STATUSWORD[self.state] | 0x0200  # bit 9: remote
        if self.state in (
            "SWITCH ON DISABLED",
            "READY TO SWITCH ON",
            "SWITCHED ON",
            "OPERATION ENABLED",
        ):
            sw |= 0x0010  # voltage enabled (bit 4), simplified
        if self.mode == cia402.MODE_HOMING and self.homed:
            sw |= cia402.SW_HOMING_ATTAINED | cia402.SW_TARGET_REACHED
        return sw

    def apply_controlword(self, cw: int) -> None:
        """The CiA 402 transitions a controlword asks for from the present state."""
        old, state = self.controlword, self.state
        self.controlword = cw
        if state == "FAULT":
            if cw & 0x80 and not old & 0x80:  # transition 15 on the rising edge
                self.state, self.error = "SWITCH ON DISABLED", 0
                self.node.emcy.reset()
            return
        if state == "FAULT REACTION ACTIVE":
            return
        enable_voltage, quick_stop = cw & 0x02, cw & 0x04
        if not enable_voltage:
            self.state = "SWITCH ON DISABLED"
        elif state == "SWITCH ON DISABLED":
            if cw & 0x87 == 0x06:
                self.state = "READY TO SWITCH ON"
        elif state == "READY TO SWITCH ON":
            if not quick_stop:
                self.state = "SWITCH ON DISABLED"
            elif cw & 0x8F == 0x07:
                self.state = "SWITCHED ON"
            elif cw & 0x8F == 0x0F:  # 3 + 4 in one go, as many drives allow
                self.state = "OPERATION ENABLED"
        elif state == "SWITCHED ON":
            if not quick_stop:
                self.state = "SWITCH ON DISABLED"
            elif cw & 0x8F == 0x0F:
                self.state = "OPERATION ENABLED"
            elif cw & 0x87 == 0x06:
                self.state = "READY TO SWITCH ON"
        elif state == "OPERATION ENABLED":
            if not quick_stop:
                option = self._value(0x605A, 2)
                self.state = "SWITCH ON DISABLED" if option == 0 else "QUICK STOP ACTIVE"
            elif cw & 0x8F == 0x07:
                self.state = "SWITCHED ON"
            elif cw & 0x87 == 0x06:
                self.state = "READY TO SWITCH ON"
            elif self.mode == cia402.MODE_HOMING and cw & 0x10 and not old & 0x10:
                self.home()
        elif (
            state == "QUICK STOP ACTIVE"
            and quick_stop
            and cw & 0x8F == 0x0F
            and self._value(0x605A, 2) in (5, 6, 7, 8)
        ):
            self.state = "OPERATION ENABLED"

    def home(self) -> None:
        """Homing (methods 35/37 and the switch methods alike, here): the drive finds its
        reference, so its encoder reads the joint's true position from now on (the
        physical joint does not move in this twin)."""
        self.encoder_shift = 0
        self.homed = True
        self.counts = self.axis.offset + round(self.q * self.axis.counts_per_joint_unit)

    def fault(self, code: int) -> None:
        """A drive fault: EMCY with ``code``, then the fault reaction (0x605E: 0 power off at
        once, else brake on the quick-stop ramp, then power off)."""
        with self.lock:
            if self.state in ("FAULT", "FAULT REACTION ACTIVE"):
                return
            self.error = code
            self.faults.append((time.time(), code))
            reaction = self._value(0x605E, 2)
            self.state = "FAULT REACTION ACTIVE" if reaction else "FAULT"
        register = REGISTER.get(code >> 12, 0x01)
        with contextlib.suppress(Exception):  # the bus is gone (the bench is closing)
            self.node.emcy.send(code, register)

    def torque_command(self, qd: float) -> float:
        """The joint torque (N·m or N) the drive applies now, from its state."""
        axis = self.axis
        if self.state == "OPERATION ENABLED" and self.mode == cia402.MODE_CST:
            limit = self._max
            permille = max(-limit, min(limit, self.target))
            return permille * axis.torque_lsb * axis.direction
        if self.state in ("QUICK STOP ACTIVE", "FAULT REACTION ACTIVE"):
            if abs(qd) < 0.02:  # at rest: the reaction ends
                if self.state == "FAULT REACTION ACTIVE":
                    self.state = "FAULT"
                elif self._value(0x605A, 2) in (1, 2, 3, 4):
                    self.state = "SWITCH ON DISABLED"
                return 0.0
            brake = self._max * axis.torque_lsb
            return max(-brake, min(brake, -20.0 * qd))  # the drive's own brake ramp
        return 0.0

    @property
    def _max(self) -> int:
        return self._value(0x6072, 1000)

    # ------------------------------------------------------------------ each SYNC

    def take_rpdo(self) -> None:
        """Apply the RPDO received before this SYNC (synchronous transmission type)."""
        rpdo = self._rpdo
        if rpdo is None or rpdo.timestamp is None:
            return
        cw, mode, target = struct.unpack(cia402.RPDO1_FORMAT, bytes(rpdo.data))
        with self.lock:
            self.mode = mode
            self.target = target - 0x10000 if target & 0x8000 else target
            if cw != self.controlword:
                self.apply_controlword(cw)
            if self.state == "OPERATION ENABLED" and self.mode == cia402.MODE_CST:
                self.received.append(self.target)

    def sense(self, q: float, qd: float, tau: float) -> None:
        """The encoder, velocity and torque the drive reports for joint state ``q``
        (rad or m), ``qd`` and the torque it applies."""
        axis = self.axis
        cpj = axis.counts_per_joint_unit
        with self.lock:
            self.q = q
            self.counts = axis.offset + round(q * cpj) + self.encoder_shift
            self.velocity = round(qd * cpj)
            self.torque_actual = round(tau * axis.direction / axis.torque_lsb)

    def send_tpdos(self) -> None:
        if self._tpdo1 is None:
            return
        with self.lock:
            t1 = struct.pack(cia402.TPDO1_FORMAT, self.counts, self.velocity)
            torque = max(-32768, min(32767, self.torque_actual))
            t2 = struct.pack(cia402.TPDO2_FORMAT, self.statusword(), self.mode, torque, self.error)
        self._tpdo1.data[:] = t1
        self._tpdo1.transmit()
        self._tpdo2.data[:] = t2
        self._tpdo2.transmit()
