"""CiA 402 on CANopen: what the controller writes to a drive, the PDO layout of the cyclic
synchronous torque loop, the power state machine's words and the error codes in words.

No I/O here except :func:`check_eds` (reads an EDS file with ``canopen``); the driver that
talks to the drives is :mod:`controller.hardware.drives`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import canopen

from controller.hardware.rigfile import Axis, RigFile

#: Modes of operation (0x6060)
MODE_HOMING = 6
MODE_CST = 10

#: Controlword commands (0x6040), CiA 402 §6.2 (bits: 0 switch on, 1 enable voltage,
#: 2 quick stop (active low), 3 enable operation, 4 homing start, 7 fault reset).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_HOMING_START = 0x001F
CW_FAULT_RESET = 0x0080

#: Statusword bits (0x6041)
SW_FAULT = 0x0008
SW_TARGET_REACHED = 0x0400
SW_HOMING_ATTAINED = 0x1000
SW_HOMING_ERROR = 0x2000

#: Power states from the statusword: (mask, value) as in CiA 402 table 30.
STATES: tuple[tuple[str, int, int], ...] = (
    ("NOT READY TO SWITCH ON", 0x4F, 0x00),
    ("SWITCH ON DISABLED", 0x4F, 0x40),
    ("READY TO SWITCH ON", 0x6F, 0x21),
    ("SWITCHED ON", 0x6F, 0x23),
    ("OPERATION ENABLED", 0x6F, 0x27),
    ("QUICK STOP ACTIVE", 0x6F, 0x07),
    ("FAULT REACTION ACTIVE", 0x4F, 0x0F),
    ("FAULT", 0x4F, 0x08),
)

#: Statuswords a drive reports in each state (the canonical bits, for the simulated drive).
STATUSWORD = {
    "NOT READY TO SWITCH ON": 0x0000,
    "SWITCH ON DISABLED": 0x0040,
    "READY TO SWITCH ON": 0x0021,
    "SWITCHED ON": 0x0023,
    "OPERATION ENABLED": 0x0027,
    "QUICK STOP ACTIVE": 0x0007,
    "FAULT REACTION ACTIVE": 0x000F,
    "FAULT": 0x0008,
}


def power_state(statusword: int) -> str:
    """The CiA 402 power state a statusword reports."""
    for name, mask, value in STATES:
        if statusword & mask == value:
            return name
    return "NOT READY TO SWITCH ON"


def next_controlword(state: str, want_on: bool, fault_reset: bool) -> int:
    """The controlword that moves a drive one transition towards operation enabled
    (``want_on``) or towards power off; a fault is left only with ``fault_reset``.

    Power goes off through the drive's own quick stop: from operation enabled the
    controlword is *quick stop*, and it stays so while the drive's quick-stop reaction runs
    (0x605A, set from the rig file's stop category: 0 off at once, 1 brake then off, 2 brake
    and hold), so the drive brakes a moving arm by itself even when the controller can no
    longer (a *disable voltage* there would cut the brake short and let the arm coast)."""
    if state in ("FAULT", "FAULT REACTION ACTIVE"):
        return CW_FAULT_RESET if fault_reset and state == "FAULT" else CW_DISABLE_VOLTAGE
    if not want_on:
        if state in ("OPERATION ENABLED", "QUICK STOP ACTIVE"):
            return CW_QUICK_STOP
        return CW_SHUTDOWN if state == "SWITCHED ON" else CW_DISABLE_VOLTAGE
    return {
        "SWITCH ON DISABLED": CW_SHUTDOWN,
        "READY TO SWITCH ON": CW_SWITCH_ON,
        "SWITCHED ON": CW_ENABLE_OPERATION,
        "OPERATION ENABLED": CW_ENABLE_OPERATION,
        "QUICK STOP ACTIVE": CW_DISABLE_VOLTAGE,
    }.get(state, CW_DISABLE_VOLTAGE)


#: The drives' own quick stop (0x605A) and fault reaction (0x605E) for each stop category
#: of IEC 60204-1: 0 removes power at once (the motor coasts), 1 brakes on the drive's
#: quick-stop ramp then removes power, 2 brakes and holds with power on.
QUICK_STOP_OPTION = {0: 0, 1: 2, 2: 6}
FAULT_REACTION_OPTION = {0: 0, 1: 2, 2: 2}

#: EMCY / 0x603F error codes in words (CiA 301 and CiA 402 annex; the common ones).
ERROR_CODES = {
    0x0000: "no error",
    0x1000: "generic error",
    0x2220: "continuous over-current (device internal)",
    0x2310: "continuous over-current",
    0x2320: "short circuit at the motor",
    0x3110: "mains over-voltage",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4210: "drive over-temperature",
    0x4310: "motor over-temperature",
    0x5441: "safe torque off input active",
    0x6320: "parameter error",
    0x7121: "motor blocked",
    0x7305: "incremental encoder 1 broken",
    0x7500: "communication error",
    0x8110: "CAN overrun (messages lost)",
    0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life guard error (controller silent)",
    0x8140: "recovered from bus off",
    0x8611: "following error",
    0x8612: "reference limit (position limit switch)",
    0xFF00: "manufacturer-specific error",
}


def error_in_words(code: int) -> str:
    """``"0x2310 continuous over-current"``; unknown codes by their class (high byte)."""
    text = ERROR_CODES.get(code) or ERROR_CODES.get(code & 0xFF00)
    if text is None:
        text = {
            0x2: "current",
            0x3: "voltage",
            0x4: "temperature",
            0x5: "device hardware",
            0x6: "device software",
            0x7: "additional modules",
            0x8: "monitoring",
            0x9: "external error",
            0xF: "additional functions",
        }.get(code >> 12, "unknown")
        text += " error"
    return f"0x{code:04X} {text}"


# ---------------------------------------------------------------------- PDO layout

#: The cyclic exchange of one drive per SYNC: (PDO, [(index, name, bits), ...]).
RPDO_LAYOUT: tuple[tuple[int, tuple[tuple[int, str, int], ...]], ...] = (
    (
        1,
        (
            (0x6040, "controlword", 16),
            (0x6060, "modes of operation", 8),
            (0x6071, "target torque", 16),
        ),
    ),
)
TPDO_LAYOUT: tuple[tuple[int, tuple[tuple[int, str, int], ...]], ...] = (
    (1, ((0x6064, "position actual", 32), (0x606C, "velocity actual", 32))),
    (
        2,
        (
            (0x6041, "statusword", 16),
            (0x6061, "mode display", 8),
            (0x6077, "torque actual", 16),
            (0x603F, "error code", 16),
        ),
    ),
)
#: struct formats of the PDOs' payloads (little-endian, as mapped above)
RPDO1_FORMAT = "<HbH"  # the target torque is packed as its 16-bit two's complement
TPDO1_FORMAT = "<ii"
TPDO2_FORMAT = "<HbhH"

#: Objects a drive's EDS must have for this driver.
REQUIRED_OBJECTS = (
    0x1000,
    0x1016,
    0x1017,
    0x1400,
    0x1600,
    0x1800,
    0x1801,
    0x1A00,
    0x1A01,
    0x603F,
    0x6040,
    0x6041,
    0x605A,
    0x605E,
    0x6060,
    0x6061,
    0x6064,
    0x606C,
    0x6071,
    0x6072,
    0x6075,
    0x6077,
    0x6098,
)


@dataclass(frozen=True)
class SdoWrite:
    """One SDO download of the configuration at start."""

    index: int
    subindex: int
    value: int
    why: str

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X} = {self.value}  ({self.why})"


def max_torque_permille(rig: RigFile, i: int) -> int:
    """The drive's own torque limit (0x6072, ‰ of rated torque): 2 % above the runtime's
    clip, so the controller's limit is the one that acts and the drive's is the backstop."""
    axis = rig.axes[i]
    return min(65535, math.ceil(1.02 * rig.torque_limits()[i] / axis.torque_lsb))


def configuration(rig: RigFile, i: int) -> list[SdoWrite]:
    """The SDO writes that configure axis ``i``'s drive at start (before the PDO mapping,
    which :mod:`controller.hardware.drives` writes through canopen's PDO maps)."""
    axis = rig.axes[i]
    can = rig.can
    writes = [
        SdoWrite(0x6060, 0, MODE_CST, "cyclic synchronous torque"),
        SdoWrite(0x6075, 0, round(axis.rated_current * 1000), "motor rated current, mA"),
        SdoWrite(
            0x6072,
            0,
            max_torque_permille(rig, i),
            f"max torque, ‰ (= {rig.torque_limits()[i] * 1.02:.2f} at the joint)",
        ),
        SdoWrite(
            0x605A,
            0,
            QUICK_STOP_OPTION[rig.safety.stop_category],
            f"quick stop: stop category {rig.safety.stop_category}",
        ),
        SdoWrite(
            0x605E,
            0,
            FAULT_REACTION_OPTION[rig.safety.stop_category],
            "fault reaction: brake on the quick-stop ramp"
            if rig.safety.stop_category
            else "fault reaction: power off",
        ),
        SdoWrite(0x1017, 0, can.drive_heartbeat_ms, "heartbeat producer, ms"),
        SdoWrite(
            0x1016,
            1,
            (can.controller_node_id << 16) | can.consumer_ms,
            f"consume the controller's heartbeat (node {can.controller_node_id}), "
            f"fault after {can.consumer_ms} ms",
        ),
    ]
    if rig.safety.joint_speed is not None:
        rpm = rig.safety.joint_speed[i] * axis.gear_ratio * 60.0 / (2.0 * math.pi)
        writes.append(SdoWrite(0x6080, 0, math.ceil(rpm), "max motor speed, rpm"))
    if rig.homing.method == "cia402":
        writes.append(SdoWrite(0x6098, 0, axis.homing_method, "homing method"))
        writes.append(
            SdoWrite(0x607C, 0, home_offset_counts(axis), f"home offset (home = {axis.home})")
        )
    return writes


def home_offset_counts(axis: Axis) -> int:
    """Counts the drive reports at the home position after homing."""
    return round(axis.home * axis.counts_per_joint_unit) + axis.offset


def check_eds(path: Path, node_id: int) -> list[str]:
    """What an EDS file lacks for this driver (empty when it has everything)."""
    try:
        od = canopen.import_od(str(path), node_id)
    except Exception as exc:
        return [f"cannot be read as an EDS file ({type(exc).__name__}: {exc})"]
    problems = [f"has no object 0x{index:04X}" for index in REQUIRED_OBJECTS if index not in od]
    device = od.get_variable(0x1000) if 0x1000 in od else None
    if device is not None:
        device_type = int(device.default or 0)
        if device_type & 0xFFFF != 402:
            problems.append(f"device type 0x{device_type:08X} is not a CiA 402 drive")
    modes = od.get_variable(0x6502) if 0x6502 in od else None
    if modes is not None and modes.default is not None and not int(modes.default) >> 9 & 1:
        problems.append("supported drive modes (0x6502) lack cyclic synchronous torque")
    return problems
