"""The rig file: one TOML file describes a real rig, validated by pydantic models.

A rig is described, not coded: its identity, kinematics, nominal dynamics and their
plausible set, per-axis calibration, the force sensor's mounting, the safety limits, the
loop rate and the devices (CANopen drives on python-can, an ATI Net F/T compatible sensor).
Units are SI throughout; an axis of a ``two-link`` rig is a revolute joint (rad, N·m), an
axis of an ``xy`` gantry a prismatic one (m, N). Errors name the field and its line:
``rig file rigs/a.toml, line 31 (axes[1].gear_ratio): must be greater than 0``.

The reference of every field is ``docs/hardware.md``; :func:`load_rig_file` reads one.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    ValidatorFunctionWrapHandler,
    field_validator,
    model_validator,
)

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Pair = tuple[Finite, Finite]
NodeId = Annotated[int, Field(ge=1, le=127)]

EXAMPLES = Path(__file__).parent / "examples"


class RigFileError(ValueError):
    """A rig file that cannot be used, with the reason in words (field and line)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Identity(_Model):
    """Who the rig is: its id on the bus (``--rig``), a name and where it stands."""

    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
    name: str = ""
    site: str = ""
    serial: str = ""


class Plausible(_Model):
    """Factors on the nominal parameters bounding the adaptive estimate's set."""

    mass: tuple[Positive, Positive] = (0.5, 2.0)
    inertia: tuple[Positive, Positive] = (0.5, 2.0)
    com: tuple[Positive, Positive] = (0.7, 1.3)
    friction: tuple[NonNegative, Positive] = (0.0, 3.0)

    @model_validator(mode="after")
    def _ordered(self) -> Plausible:
        for name in ("mass", "inertia", "com", "friction"):
            lo, hi = getattr(self, name)
            if not lo <= 1.0 <= hi:
                raise ValueError(f"{name} factors ({lo}, {hi}) must bracket 1 (lo ≤ 1 ≤ hi)")
        return self


class TwoLinkDynamics(_Model):
    """Nominal 2-link arm (m, kg, kg·m²); the law adapts within ``plausible``."""

    l1: Positive = 0.40
    l2: Positive = 0.40
    m1: Positive = 3.0
    m2: Positive = 2.0
    lc1: NonNegative = 0.20
    lc2: NonNegative = 0.25
    I1: Positive = 0.04
    I2: Positive = 0.03
    gravity: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0
    plausible: Plausible = Plausible()

    @model_validator(mode="after")
    def _inside_links(self) -> TwoLinkDynamics:
        if self.lc1 > self.l1 or self.lc2 > self.l2:
            raise ValueError("each centre of mass (lc1, lc2) must lie on its link (≤ l1, l2)")
        return self


class XYDynamics(_Model):
    """Nominal XY gantry: the mass each axis moves (the x carriage carries the y axis) and
    its viscous friction."""

    mass_x: Positive = 6.0  # kg, moved by the x motor (both carriages and the handle)
    mass_y: Positive = 2.5  # kg, moved by the y motor
    viscous_x: NonNegative = 8.0  # N·s/m
    viscous_y: NonNegative = 5.0  # N·s/m
    plausible: Plausible = Plausible()


class Workspace(_Model):
    """Where the hand may go, m in the base frame: a ring for a 2-link arm
    (``reach``), a rectangle for a gantry (``x``, ``y``)."""

    reach: tuple[NonNegative, Positive] | None = None
    x: Pair | None = None
    y: Pair | None = None


class Axis(_Model):
    """One joint: its drive (CANopen node) and how its counts become SI units.

    ``position = direction · (counts − offset) / (counts_per_unit · gear_ratio)`` in rad
    (two-link) or m (xy); ``counts_per_unit`` counts per motor rad (or per motor m),
    ``gear_ratio`` motor units per joint unit (a belt pulley of radius r: 1/r rad per m).
    The joint's torque (N·m, or N) is ``direction · gear_ratio · torque_constant · current``.
    """

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]
    node_id: NodeId
    eds: str = "cia402-drive.eds"
    counts_per_unit: Positive
    gear_ratio: Positive = 1.0
    direction: Literal[1, -1] = 1
    offset: int = 0  # counts at the joint's zero (absolute calibration)
    torque_constant: Positive  # motor N·m/A (N/A for a linear motor)
    rated_current: Positive  # A, the drive's 0x6075; target torque is ‰ of it
    limits: Pair  # joint position limits, rad or m
    home: Finite = 0.0  # joint position the homing switch or method sets, rad or m
    homing_method: Annotated[int, Field(ge=-128, le=127)] = 37  # 0x6098 (37: current pos.)

    @field_validator("limits")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not value[0] < value[1]:
            raise ValueError(f"limits {list(value)} must be [lower, upper] with lower < upper")
        return value

    @property
    def counts_per_joint_unit(self) -> float:
        """Encoder counts per rad (or m) of the joint, signed by the direction."""
        return self.direction * self.counts_per_unit * self.gear_ratio

    @property
    def joint_torque_per_amp(self) -> float:
        """N·m (or N) at the joint per motor ampere, signed by the direction."""
        return self.direction * self.gear_ratio * self.torque_constant

    @property
    def torque_lsb(self) -> float:
        """The drive's torque quantum at the joint: one ‰ of rated torque, N·m (or N)."""
        return self.gear_ratio * self.torque_constant * self.rated_current / 1000.0


class Mounting(_Model):
    """Where the force sensor sits: ``frame`` is the body it is fixed to (``link2`` of a
    2-link arm turns with ``q1 + q2``; ``base`` for a gantry's handle), ``rotation_deg`` its
    x axis from that body's x axis, ``offset`` its origin from the handle centre (m; the
    planar force is the same at both), ``bias`` N subtracted in the sensor's frame."""

    frame: Literal["link2", "base"] = "link2"
    rotation_deg: Annotated[float, Field(ge=-360.0, le=360.0)] = 0.0
    offset: tuple[Finite, Finite, Finite] = (0.0, 0.0, 0.0)
    bias: Pair = (0.0, 0.0)


class ForceSensor(_Model):
    """An ATI Net F/T compatible sensor streaming RDT over UDP (port 49152)."""

    kind: Literal["netft"] = "netft"
    address: str
    port: Annotated[int, Field(ge=1, le=65535)] = 49152
    counts_per_force: Positive = 1_000_000.0  # counts per N (the sensor's calibration)
    counts_per_torque: Positive = 1_000_000.0  # counts per N·m
    bias_at_start: bool = True  # tell the sensor to zero itself (software bias) at configure
    stale_ticks: Annotated[int, Field(ge=1, le=200)] = 2  # ticks without a new sample: fault
    mounting: Mounting = Mounting()


class Safety(_Model):
    """Limits the controller enforces on its own; the drives get theirs from these."""

    torque: Pair  # N·m (or N) per axis, clipped on every write
    current: Pair | None = None  # A per motor; the torque limit is the smaller one
    speed: Positive = 1.5  # m/s of the hand, above it a safety stop
    joint_speed: Pair | None = None  # rad/s (or m/s) per axis: the drives' 0x6080
    torque_rate: Positive = 200.0  # N·m/s, fastest configuration fade
    force: Positive = 80.0  # N of measured human force
    stop_category: Literal[0, 1, 2] = 1  # the drives' own quick stop (0x605A), IEC 60204-1
    watchdog_s: Annotated[float, Field(ge=0.01, le=5.0)] = 0.25

    @field_validator("torque", "current", "joint_speed")
    @classmethod
    def _positive(cls, value: tuple[float, float] | None) -> tuple[float, float] | None:
        if value is not None and not all(v > 0.0 for v in value):
            raise ValueError(f"{list(value)} must be two positive numbers")
        return value


class Can(_Model):
    """The drive bus: a python-can interface and channel (``socketcan``/``can0`` on a rig
    PC), its bitrate, the controller's own node id (its heartbeat) and the heartbeat times."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: Literal[125_000, 250_000, 500_000, 1_000_000] = 1_000_000
    controller_node_id: NodeId = 127
    heartbeat_ms: Annotated[int, Field(ge=1, le=1000)] = 10  # the controller's, from its loop
    consumer_ms: Annotated[int, Field(ge=2, le=5000)] = 50  # drives fault after this silence
    drive_heartbeat_ms: Annotated[int, Field(ge=1, le=1000)] = 20  # the drives' (0x1017)
    drive_timeout_ms: Annotated[int, Field(ge=2, le=5000)] = 100  # controller's consumer

    @model_validator(mode="after")
    def _times(self) -> Can:
        if self.consumer_ms < 2 * self.heartbeat_ms:
            raise ValueError(
                f"consumer_ms ({self.consumer_ms}) must be at least twice heartbeat_ms "
                f"({self.heartbeat_ms}), or one late heartbeat faults the drives"
            )
        if self.drive_timeout_ms < 2 * self.drive_heartbeat_ms:
            raise ValueError(
                f"drive_timeout_ms ({self.drive_timeout_ms}) must be at least twice "
                f"drive_heartbeat_ms ({self.drive_heartbeat_ms})"
            )
        return self


class Homing(_Model):
    """How the rig learns where its joints are before any session: ``absolute`` encoders
    with the stored ``offset`` of each axis (checked against the joint limits), or the
    drives' own ``cia402`` homing mode (0x6098 method, run with ``--home``)."""

    method: Literal["absolute", "cia402"] = "absolute"


class RigFile(_Model):
    """A whole rig file (fields validated in this order, so later checks see earlier ones)."""

    rig: Identity
    kinematics: Literal["two-link", "xy"]
    rate_hz: Annotated[float, Field(ge=100.0, le=4000.0)] = 1000.0
    can: Can = Can()
    homing: Homing = Homing()
    dynamics: TwoLinkDynamics | XYDynamics
    workspace: Workspace = Workspace()
    axes: list[Axis]
    force_sensor: ForceSensor
    safety: Safety
    #: the folder of the file, where relative EDS paths are found (not a TOML field)
    base_dir: Path = Field(default=Path("."), exclude=True)

    @field_validator("dynamics", mode="wrap")
    @classmethod
    def _dynamics_of_kinematics(
        cls, value: object, handler: ValidatorFunctionWrapHandler, info: ValidationInfo
    ) -> object:
        """``[dynamics]`` read as the model of the declared kinematics (not the first fit)."""
        model = XYDynamics if info.data.get("kinematics") == "xy" else TwoLinkDynamics
        if isinstance(value, TwoLinkDynamics | XYDynamics):
            value = value.model_dump()
        return model.model_validate(value)

    @field_validator("axes")
    @classmethod
    def _axes(cls, axes: list[Axis], info: ValidationInfo) -> list[Axis]:
        if len(axes) != 2:
            raise ValueError(f"a planar rig has 2 axes, not {len(axes)}")
        ids = [a.node_id for a in axes]
        can = info.data.get("can")
        controller_id = can.controller_node_id if isinstance(can, Can) else None
        if len(set(ids)) != len(ids) or controller_id in ids:
            raise ValueError(
                f"node ids {ids} and the controller's ({controller_id}) must all differ"
            )
        names = [a.name for a in axes]
        if len(set(names)) != len(names):
            raise ValueError(f"axis names {names} must differ")
        for axis in axes:
            lo, hi = axis.limits
            if info.data.get("kinematics") == "two-link" and (
                lo < -2 * math.pi or hi > 2 * math.pi
            ):
                raise ValueError(
                    f"axis {axis.name}: limits {list(axis.limits)} rad exceed one turn"
                )
            if not lo <= axis.home <= hi:
                raise ValueError(f"axis {axis.name}: home {axis.home} lies outside its limits")
        return axes

    # ------------------------------------------------------------------ derived

    def eds_path(self, axis: Axis) -> Path:
        """The axis's EDS file: relative to the rig file, else one of the examples."""
        path = Path(axis.eds)
        if path.is_absolute():
            return path
        local = self.base_dir / path
        return local if local.exists() else EXAMPLES / path

    def workspace_box(self) -> tuple[float, float, float, float] | None:
        """An xy gantry's reach of the hand, ``(x_lo, x_hi, y_lo, y_hi)`` m: the file's
        ``[workspace]`` rectangle, else its axes' limits; ``None`` for a 2-link arm."""
        if self.kinematics != "xy":
            return None
        w = self.workspace
        x = w.x if w.x is not None else self.axes[0].limits
        y = w.y if w.y is not None else self.axes[1].limits
        return (float(x[0]), float(x[1]), float(y[0]), float(y[1]))

    def torque_limits(self) -> tuple[float, float]:
        """Per-axis torque (N·m or N) the runtime clips to: the safety torque, or the
        current limit times the joint's torque per ampere when that is smaller."""
        out = []
        for i, axis in enumerate(self.axes):
            limit = self.safety.torque[i]
            if self.safety.current is not None:
                limit = min(limit, self.safety.current[i] * abs(axis.joint_torque_per_amp))
            out.append(limit)
        return (out[0], out[1])


# ---------------------------------------------------------------------- loading


def _key_lines(text: str) -> dict[tuple[str | int, ...], int]:
    """Line (1-based) of every key and table of a TOML text, by its path
    (``("axes", 1, "gear_ratio")``): enough to point a reader at a field."""
    lines: dict[tuple[str | int, ...], int] = {}
    table: tuple[str | int, ...] = ()
    arrays: dict[tuple[str | int, ...], int] = {}
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if m := re.fullmatch(r"\[\[\s*([A-Za-z0-9_.\-\s]+?)\s*\]\]", line):
            base: tuple[str | int, ...] = tuple(p.strip() for p in m.group(1).split("."))
            arrays[base] = arrays.get(base, -1) + 1
            table = (*base, arrays[base])
            lines.setdefault(table, n)
            lines.setdefault(base, n)
        elif m := re.fullmatch(r"\[\s*([A-Za-z0-9_.\-\s]+?)\s*\]", line):
            parts = [p.strip() for p in m.group(1).split(".")]
            path: list[str | int] = []
            for part in parts:  # a sub-table of an array of tables belongs to its last entry
                path.append(part)
                key = tuple(path)
                if key in arrays:
                    path.append(arrays[key])
            table = tuple(path)
            lines.setdefault(table, n)
        elif m := re.match(r"([A-Za-z0-9_\-\"]+)\s*=", line):
            lines.setdefault((*table, m.group(1).strip('"')), n)
    return lines


def _locate(loc: tuple[str | int, ...], lines: dict[tuple[str | int, ...], int]) -> int | None:
    """The line of the deepest part of ``loc`` the file names."""
    parts = tuple(p for p in loc if not (isinstance(p, str) and "[" in p))
    # pydantic names a union member by its class; the TOML path has no such part
    parts = tuple(p for p in parts if p not in ("TwoLinkDynamics", "XYDynamics"))
    for end in range(len(parts), 0, -1):
        if parts[:end] in lines:
            return lines[parts[:end]]
    return None


def _field(loc: tuple[str | int, ...]) -> str:
    out = ""
    for part in loc:
        if part in ("TwoLinkDynamics", "XYDynamics"):
            continue
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "the file"


def parse_rig_file(text: str, *, source: str = "<text>", base_dir: Path | None = None) -> RigFile:
    """A :class:`RigFile` from TOML text, or :class:`RigFileError` naming field and line."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RigFileError(f"rig file {source}: not valid TOML: {exc}") from None
    lines = _key_lines(text)
    try:
        rig = RigFile.model_validate({**data, "base_dir": base_dir or Path(".")})
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            loc = tuple(err["loc"])
            line = _locate(loc, lines)
            where = f"line {line} " if line is not None else ""
            message = str(err["msg"]).removeprefix("Value error, ")
            if err["type"] == "missing":
                message = "required but missing"
            elif err["type"] == "extra_forbidden":
                message = "is not a rig file field (a typo?)"
            problems.append(f"{where}({_field(loc)}): {message}")
        raise RigFileError(f"rig file {source}: " + "; ".join(problems)) from None
    for axis in rig.axes:
        eds = rig.eds_path(axis)
        if not eds.exists():
            line = _locate(("axes", rig.axes.index(axis), "eds"), lines)
            raise RigFileError(
                f"rig file {source}: line {line} (axes[{rig.axes.index(axis)}].eds): "
                f"EDS file {axis.eds!r} not found next to the rig file or in the examples"
            )
    return rig


def load_rig_file(path: str | Path) -> RigFile:
    """Read and validate the rig file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise RigFileError(f"rig file {path}: cannot be read ({exc.strerror or exc})") from None
    return parse_rig_file(text, source=str(path), base_dir=path.parent)
