"""``rehab rig check FILE``: what the controller would do with a rig file, without power."""

from __future__ import annotations

import math

from controller.hardware import cia402
from controller.hardware.rigfile import RigFile, RigFileError, load_rig_file


def describe(rig: RigFile) -> list[str]:
    """The devices, the PDO mapping, the SDO configuration, the calibration and the limits,
    one line each, as the controller will apply them."""
    unit, torque = ("rad", "N·m") if rig.kinematics == "two-link" else ("m", "N")
    can, fs, safety = rig.can, rig.force_sensor, rig.safety
    out = [
        f"rig {rig.rig.id} ({rig.rig.name or 'unnamed'}): {rig.kinematics}, {rig.rate_hz:g} Hz",
        f"drive bus: python-can {can.interface!r} channel {can.channel!r} at "
        f"{can.bitrate // 1000} kbit/s; SYNC every {1000.0 / rig.rate_hz:g} ms from the "
        f"control loop",
        f"  controller heartbeat: node {can.controller_node_id} every {can.heartbeat_ms} ms from "
        f"the loop; the drives fault {can.consumer_ms} ms after the last one",
        f"  drive heartbeats every {can.drive_heartbeat_ms} ms; the rig faults after "
        f"{can.drive_timeout_ms} ms without one",
    ]
    for i, axis in enumerate(rig.axes):
        out.append(
            f"axis {i + 1} {axis.name}: CiA 402 node {axis.node_id}, EDS {rig.eds_path(axis)}"
        )
        for problem in cia402.check_eds(rig.eds_path(axis), axis.node_id):
            out.append(f"  EDS PROBLEM: {problem}")
        out.append(
            f"  calibration: {axis.counts_per_joint_unit:.1f} counts/{unit} "
            f"(direction {axis.direction:+d}, gear {axis.gear_ratio:g}), offset {axis.offset} "
            f"counts; {axis.joint_torque_per_amp:.3f} {torque}/A; 1 ‰ of rated torque = "
            f"{axis.torque_lsb:.4f} {torque}"
        )
        out.append(
            f"  limits: position [{axis.limits[0]:g}, {axis.limits[1]:g}] {unit}, torque "
            f"±{rig.torque_limits()[i]:.2f} {torque} (drive's own 0x6072: "
            f"{cia402.max_torque_permille(rig, i)} ‰)"
        )
        for write in cia402.configuration(rig, i):
            out.append(f"  SDO {write}")
    for number, fields in cia402.RPDO_LAYOUT:
        mapped = ", ".join(f"0x{index:04X} {name}" for index, name, _ in fields)
        out.append(f"RPDO{number} (each SYNC, controller → drive): {mapped}")
    for number, fields in cia402.TPDO_LAYOUT:
        mapped = ", ".join(f"0x{index:04X} {name}" for index, name, _ in fields)
        out.append(f"TPDO{number} (on each SYNC, drive → controller): {mapped}")
    m = fs.mounting
    out += [
        f"force sensor: Net F/T RDT at {fs.address}:{fs.port}, {fs.counts_per_force:g} counts/N,"
        f" {fs.counts_per_torque:g} counts/N·m; bias at start: "
        f"{'yes' if fs.bias_at_start else 'no'}"
        f"; fault after {fs.stale_ticks} ticks without a new reading",
        f"  mounted on {m.frame}, rotated {m.rotation_deg:g}°, offset {list(m.offset)} m, bias "
        f"{list(m.bias)} N",
        f"safety: torque ±{list(rig.torque_limits())} {torque}, hand speed {safety.speed:g} m/s, "
        f"force {safety.force:g} N, torque rate {safety.torque_rate:g} {torque}/s, watchdog "
        f"{safety.watchdog_s:g} s, drives' quick stop: category {safety.stop_category}",
        f"homing: {rig.homing.method}"
        + (
            " (stored offsets, each joint checked inside its limits at start)"
            if rig.homing.method == "absolute"
            else " (the drives' homing mode 0x6098, run with --home; a rig not homed refuses "
            "to start)"
        ),
    ]
    if rig.kinematics == "two-link":
        d = rig.dynamics
        reach = rig.workspace.reach
        out.append(
            f"dynamics: two-link l1 {getattr(d, 'l1', math.nan):g} m, l2 "
            f"{getattr(d, 'l2', math.nan):g} m; workspace reach "
            + (f"{reach[0]:g}–{reach[1]:g} m" if reach else "the arm's")
        )
    else:
        ws = rig.workspace
        out.append(
            "dynamics: xy gantry; workspace "
            + (f"x {list(ws.x)} m, y {list(ws.y)} m" if ws.x and ws.y else "the axes' limits")
        )
    return out


def check(path: str) -> tuple[int, str]:
    """``(exit code, text)``: 0 and the description, or 2 and the reason."""
    try:
        rig = load_rig_file(path)
    except RigFileError as exc:
        return 2, str(exc)
    lines = describe(rig)
    problems = [line for line in lines if "EDS PROBLEM" in line]
    if problems:
        return 2, "\n".join([*lines, f"rig file {path}: {len(problems)} EDS problem(s)"])
    return 0, "\n".join(lines)
