"""Low-rate control messages (JSON on the wire), validated by pydantic.

Every message carries ``v`` (the schema version) and forbids unknown fields. The bounds of
region parameters are the law's own (:data:`controller.law.params.BOUNDS`), so the server
refuses what the controller would refuse; the controller still validates again.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.law.params import BOUNDS

SCHEMA_VERSION: Literal[1] = 1


def _bounded(name: str, description: str) -> Any:
    b = BOUNDS[name]
    return Field(
        default=None, ge=b.low, le=b.high, description=f"{description}, {b.unit}".rstrip(", ")
    )


class Message(BaseModel):
    """Base of every control message."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    v: Literal[1] = SCHEMA_VERSION


class RegionParams(BaseModel):
    """The law parameters a server may change; ``None`` keeps the rig's current value.

    Limits (force, torque, speed), gains (``K_s``, ``L``, ``α``) belong to the rig and cannot
    be changed over the network.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    a_h: Annotated[float | None, _bounded("a_h", "H-DR radius")] = None
    a: Annotated[float | None, _bounded("a", "stiffness steepness")] = None
    k1: Annotated[float | None, _bounded("k1", "stiffness scale")] = None
    p: Annotated[float | None, _bounded("p", "relative R-DR threshold")] = None
    h_t: Annotated[float | None, _bounded("h_t", "TS-SR width")] = None
    beta: Annotated[float | None, _bounded("beta", "retaining half-angle")] = None
    w_s: Annotated[float | None, _bounded("w_s", "sliding fade-out")] = None
    a_r_reading: Literal["paper", "exact"] | None = None

    def changes(self) -> dict[str, Any]:
        """The fields that are set."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


ExerciseKind = Literal["circle", "ellipse", "line", "figure8"]


class Exercise(BaseModel):
    """The movement to practise, in the rig's base frame (m, s).

    ``size`` is the radius (circle), the semi-axes (ellipse), the half-length and unused
    (line, centred on ``center`` along ``angle``) or the width and height (figure8).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    kind: ExerciseKind = "circle"
    center: tuple[float, float] = (0.0, 0.45)
    size: tuple[float, float] = (0.10, 0.10)
    angle: float = Field(default=0.0, ge=-math.pi, le=math.pi, description="rad")
    period: float = Field(default=8.0, ge=1.0, le=120.0, description="s per repetition")
    repetitions: int | None = Field(default=None, ge=1, le=1000)
    duration: float | None = Field(default=None, gt=0.0, le=7200.0, description="s")

    @model_validator(mode="after")
    def _sizes(self) -> Exercise:
        for value in (*self.center, *self.size):
            if not math.isfinite(value) or abs(value) > 2.0:
                raise ValueError("center and size must be finite and within ±2 m")
        if min(self.size) <= 0.0:
            raise ValueError("size must be positive")
        return self


class ConfigRequest(Message):
    """Ask the rig to change region parameters and/or the exercise (acknowledged)."""

    request_id: str = Field(min_length=1, max_length=64)
    params: RegionParams | None = None
    exercise: Exercise | None = None
    ramp_s: float = Field(default=2.0, ge=0.0, le=30.0, description="bumpless transfer time, s")
    reason: str = Field(default="", max_length=500)
    user: str = Field(default="", max_length=100)


class ConfigAck(Message):
    """The rig's answer to a :class:`ConfigRequest`."""

    request_id: str
    accepted: bool
    reason: str = ""
    params: dict[str, Any] = Field(default_factory=dict)
    exercise: Exercise | None = None


CommandKind = Literal["start", "stop", "estop", "reset"]


class Command(Message):
    """Start a session (with its id), stop it, emergency stop, or reset after a stop."""

    command_id: str = Field(min_length=1, max_length=64)
    kind: CommandKind
    session_id: str = Field(default="", max_length=64)


class CommandAck(Message):
    command_id: str
    kind: CommandKind
    accepted: bool
    reason: str = ""
    state: str = ""
    session_id: str = ""
    first_seq: int | None = None
    last_seq: int | None = None


EventKind = Literal[
    "safety_stop",
    "emergency_stop",
    "fault",
    "guard",
    "overrun",
    "config_applied",
    "session_started",
    "session_ended",
    "reset",
]


class Event(Message):
    """Something the rig wants recorded; ``snapshot`` holds the state at that moment."""

    kind: EventKind
    t: float
    seq: int
    session_id: str = ""
    detail: str = ""
    snapshot: dict[str, Any] = Field(default_factory=dict)


class LoopStats(BaseModel):
    """Health of the fixed-rate loop since start (periods in µs)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rate_hz: float
    ticks: int
    period_mean_us: float
    jitter_p50_us: float
    jitter_p99_us: float
    jitter_max_us: float
    overruns: int
    queue_depth: int
    dropped_samples: int
    frames_sent: int
    frames_held: int
    malformed_messages: int


class Status(Message):
    """Periodic health of a rig."""

    rig: str
    state: str
    session_id: str = ""
    seq: int
    t: float
    stop_reason: str = ""
    params: dict[str, Any] = Field(default_factory=dict)
    exercise: Exercise | None = None
    loop: LoopStats


class ReplayRequest(Message):
    """Ask the rig for the telemetry samples ``from_seq ≤ seq ≤ to_seq`` it still holds."""

    from_seq: int = Field(ge=0)
    to_seq: int = Field(ge=0)
    session_id: str = Field(default="", max_length=64)

    @model_validator(mode="after")
    def _order(self) -> ReplayRequest:
        if self.to_seq < self.from_seq:
            raise ValueError("to_seq must not be below from_seq")
        if self.to_seq - self.from_seq > 10_000_000:
            raise ValueError("a replay covers at most 10 000 000 samples")
        return self


class StoredAck(Message):
    """The server has stored every sample of ``session_id`` up to ``up_to_seq``."""

    session_id: str = Field(min_length=1, max_length=64)
    up_to_seq: int = Field(ge=0)
