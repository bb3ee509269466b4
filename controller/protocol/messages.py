"""Low-rate control messages (JSON on the wire), validated by pydantic.

Every message carries ``v`` (the schema version) and forbids unknown fields. The bounds of
region parameters are the law's own (:data:`controller.law.params.BOUNDS`), so the server
refuses what the controller would refuse; the controller still validates again.
"""

from __future__ import annotations

import functools
import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.arm.planar2 import TwoLinkParams
from controller.law.params import BOUNDS
from controller.paths.trajectories import (
    PATH_INVALID,
    PATH_NEAR_SINGULARITY,
    PATH_OUTSIDE_REACH,
    Circle,
    Ellipse,
    FigureEight,
    Line,
    Trajectory,
    TrajectoryError,
    validate,
    validate_box,
)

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


#: Shortest session with a fixed duration (s): the path's 1 s speed-up and 1 s slow-down.
MIN_DURATION = 2.0
#: Longest session (s), whether set by ``duration`` or by ``repetitions × period``.
MAX_SESSION = 7200.0
#: Peak speed of the desired point along the path (m/s): a rehabilitation movement, well
#: below the rigs' 2 m/s safety stop; a rig re-checks against its own speed limit.
MAX_PATH_SPEED = 1.0
#: Largest |centre| or size of a path (m), before the workspace check.
MAX_COORDINATE = 2.0
#: Time per repetition (s), shortest and longest.
PERIOD_RANGE = (1.0, 120.0)
#: Repetitions of a session, fewest and most.
REPETITIONS_RANGE = (1, 1000)
#: The geometry the wire schema checks a path against: the product's rig (two 0.40 m
#: links, base at the origin). A rig checks again against its own links and its ``a_t``.
WORKSPACE = TwoLinkParams()


class Exercise(BaseModel):
    """The movement to practise, in the rig's base frame (m, s).

    ``size`` is the radius (circle), the semi-axes (ellipse), the half-length and unused
    (line, centred on ``center`` along ``angle``) or the width and height (figure8).
    ``duration`` (s, at least :data:`MIN_DURATION`) or ``repetitions`` end the session by
    themselves; with neither it runs until stopped. The whole path must lie in the
    workspace of :data:`WORKSPACE` (2 cm from its edges) and its peak speed must not
    exceed :data:`MAX_PATH_SPEED`.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    kind: ExerciseKind = "circle"
    center: tuple[float, float] = (0.0, 0.45)
    size: tuple[float, float] = (0.10, 0.10)
    angle: float = Field(default=0.0, ge=-math.pi, le=math.pi, description="rad")
    period: float = Field(
        default=8.0, ge=PERIOD_RANGE[0], le=PERIOD_RANGE[1], description="s per repetition"
    )
    repetitions: int | None = Field(default=None, ge=REPETITIONS_RANGE[0], le=REPETITIONS_RANGE[1])
    duration: float | None = Field(
        default=None, ge=MIN_DURATION, le=MAX_SESSION, description="s, at least 2 s"
    )

    @model_validator(mode="after")
    def _feasible(self) -> Exercise:
        problem = exercise_problem(self)
        if problem:
            raise ValueError(problem)
        return self

    def path(self) -> Trajectory:
        """The path of this exercise (``TrajectoryError`` for impossible sizes)."""
        c = self.center
        if self.kind == "circle":
            return Circle(center=c, radius=self.size[0], period=self.period)
        if self.kind == "ellipse":
            return Ellipse(center=c, semi_axes=self.size, angle=self.angle, period=self.period)
        if self.kind == "line":
            ux = math.cos(self.angle) * self.size[0]
            uy = math.sin(self.angle) * self.size[0]
            return Line(
                start=(c[0] - ux, c[1] - uy), end=(c[0] + ux, c[1] + uy), period=self.period
            )
        return FigureEight(center=c, width=self.size[0], height=self.size[1], period=self.period)


#: Why an exercise is refused, by code (the ``code`` of :class:`ExerciseProblem`, the API's
#: problem type ``urn:rehab:problem:<code>``), with a title for each: one list for the
#: wire, the server and the dashboard (generated into ``web/src/api/constants.ts``).
EXERCISE_PROBLEMS: dict[str, str] = {
    "not-finite": "a value of the path is not a finite number",
    "coordinates-out-of-range": "the centre or the size is out of range",
    "size-not-positive": "the size of the path is not above zero",
    "period-out-of-range": "the time per repetition is out of range",
    "duration-out-of-range": "the duration is out of range",
    "repetitions-out-of-range": "the number of repetitions is out of range",
    "session-too-long": "the repetitions take longer than the longest session",
    "kind-unknown": "the kind of path is unknown",
    PATH_OUTSIDE_REACH: "the path leaves what the rig can reach",
    PATH_NEAR_SINGULARITY: "the path comes too close to where the arm is stretched or folded",
    "path-too-fast": "the hand would move faster than the rig allows",
    PATH_INVALID: "the path cannot be built",
}
ExerciseProblemCode = Literal[
    "not-finite", "coordinates-out-of-range", "size-not-positive", "period-out-of-range",
    "duration-out-of-range", "repetitions-out-of-range", "session-too-long", "kind-unknown",
    "path-outside-reach", "path-near-singularity", "path-too-fast", "path-invalid",
]  # fmt: skip


class ExerciseProblem(BaseModel):
    """Why an exercise cannot run on a rig: ``code`` (one of :data:`EXERCISE_PROBLEMS`),
    ``detail`` in words (SI units), and the numbers it rests on in ``values`` (m, m/s, s;
    a few words, such as the edge a path comes near, as strings)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    code: ExerciseProblemCode
    detail: str = Field(max_length=2000)
    values: dict[str, float | str] = Field(default_factory=dict)


def problem_of(exc: Exception) -> ExerciseProblem | None:
    """The :class:`ExerciseProblem` a refusal raised as ``TrajectoryError`` carries (its
    code and numbers), or ``None`` for any other error."""
    if not isinstance(exc, TrajectoryError):
        return None
    code = exc.code if exc.code in EXERCISE_PROBLEMS else PATH_INVALID
    return ExerciseProblem.model_validate(
        {"code": code, "detail": str(exc)[:2000], "values": exc.values}
    )


def exercise_problem(
    ex: Exercise,
    *,
    l1: float = WORKSPACE.l1,
    l2: float = WORKSPACE.l2,
    a_t: float = 0.0,
    max_speed: float = MAX_PATH_SPEED,
    workspace: tuple[float, float, float, float] | None = None,
) -> str:
    """What makes ``ex`` impossible, in words, or ``""`` (:func:`exercise_issue`'s detail)."""
    issue = exercise_issue(ex, l1=l1, l2=l2, a_t=a_t, max_speed=max_speed, workspace=workspace)
    return issue.detail if issue is not None else ""


def exercise_issue(
    ex: Exercise,
    *,
    l1: float = WORKSPACE.l1,
    l2: float = WORKSPACE.l2,
    a_t: float = 0.0,
    max_speed: float = MAX_PATH_SPEED,
    workspace: tuple[float, float, float, float] | None = None,
) -> ExerciseProblem | None:
    """What makes ``ex`` impossible on an arm of links ``l1, l2`` (m) with a TS-SR radius
    ``a_t`` (m), or ``None``; with ``workspace = (x_lo, x_hi, y_lo, y_hi)`` (m) on an xy
    gantry whose hand reaches that rectangle instead (``l1, l2`` unused; the path 2 cm
    inside it, :func:`~controller.paths.trajectories.validate_box`). Checks the values
    themselves (for objects built without validation), the session's length, the path's
    workspace and singularities, and its peak speed (m/s)."""

    def issue(code: ExerciseProblemCode, detail: str, **values: float | str) -> ExerciseProblem:
        return ExerciseProblem(code=code, detail=detail, values=values)

    values = (*ex.center, *ex.size, ex.angle, ex.period)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        return issue("not-finite", "center, size, angle and period must be finite numbers")
    if any(abs(v) > MAX_COORDINATE for v in (*ex.center, *ex.size)):
        return issue(
            "coordinates-out-of-range",
            f"center and size must lie within ±{MAX_COORDINATE:g} m",
            max_m=MAX_COORDINATE,
        )
    if min(ex.size) <= 0.0:
        return issue("size-not-positive", "size must be positive")
    if not PERIOD_RANGE[0] <= ex.period <= PERIOD_RANGE[1]:
        return issue(
            "period-out-of-range",
            f"period = {ex.period!r} s must lie in [{PERIOD_RANGE[0]:g}, {PERIOD_RANGE[1]:g}] s",
            period_s=float(ex.period), min_s=PERIOD_RANGE[0], max_s=PERIOD_RANGE[1],
        )  # fmt: skip
    if ex.duration is not None and not (
        math.isfinite(ex.duration) and MIN_DURATION <= ex.duration <= MAX_SESSION
    ):
        return issue(
            "duration-out-of-range",
            f"duration = {ex.duration!r} s must lie in [{MIN_DURATION:g}, {MAX_SESSION:g}] s "
            "(the path needs 1 s to speed up and 1 s to come to rest)",
            min_s=MIN_DURATION, max_s=MAX_SESSION,
        )  # fmt: skip
    if ex.repetitions is not None:
        low, high = REPETITIONS_RANGE
        if not low <= ex.repetitions <= high:
            return issue(
                "repetitions-out-of-range",
                f"repetitions = {ex.repetitions!r} must lie in [{low}, {high}]",
                min=low, max=high,
            )  # fmt: skip
        if ex.duration is None and ex.repetitions * ex.period > MAX_SESSION:
            return issue(
                "session-too-long",
                f"repetitions × period = {ex.repetitions * ex.period:g} s exceeds the longest "
                f"session, {MAX_SESSION:g} s",
                session_s=float(ex.repetitions * ex.period), max_s=MAX_SESSION,
            )  # fmt: skip
    if ex.kind not in ("circle", "ellipse", "line", "figure8"):
        return issue(
            "kind-unknown", f"kind = {ex.kind!r} is not one of circle, ellipse, line, figure8"
        )
    center = (float(ex.center[0]), float(ex.center[1]))
    size = (float(ex.size[0]), float(ex.size[1]))
    geometry = (ex.kind, center, size, float(ex.angle), float(ex.period))
    box = None if workspace is None else tuple(float(v) for v in workspace)
    return _path_problem(geometry, float(l1), float(l2), float(a_t), float(max_speed), box)


@functools.lru_cache(maxsize=256)
def _path_problem(
    geometry: tuple[ExerciseKind, tuple[float, float], tuple[float, float], float, float],
    l1: float,
    l2: float,
    a_t: float,
    max_speed: float,
    box: tuple[float, ...] | None = None,
) -> ExerciseProblem | None:
    """The path part of :func:`exercise_issue` (the dense sampling, a few ms), cached:
    every status message carries the rig's exercise."""
    kind, center, size, angle, period = geometry
    ex = Exercise.model_construct(kind=kind, center=center, size=size, angle=angle, period=period)
    try:
        path = ex.path()
        if box is None:
            validate(path, l1=l1, l2=l2, a_t=a_t)
        else:
            validate_box(path, box=(box[0], box[1], box[2], box[3]))
        speed = path.max_speed()
    except TrajectoryError as exc:
        return problem_of(exc)
    if speed > max_speed:
        return ExerciseProblem(
            code="path-too-fast",
            detail=f"the path's peak speed {speed:.3g} m/s exceeds {max_speed:.3g} m/s: "
            "make it smaller or the period longer",
            values={"speed_m_s": float(speed), "max_m_s": float(max_speed)},
        )
    return None


class ConfigRequest(Message):
    """Ask the rig to change region parameters and/or the exercise (acknowledged).

    Ids and parameters only: the therapist's reason for a change stays in the server's
    audit trail and never goes on the bus."""

    request_id: str = Field(min_length=1, max_length=64)
    session_id: str = Field(
        default="",
        max_length=64,
        description="the session this configuration prepares; a rig that requires it "
        "(RuntimeLimits.start_needs_config) starts only the session it was configured for",
    )
    params: RegionParams | None = None
    exercise: Exercise | None = None
    ramp_s: float = Field(
        default=2.0,
        ge=0.0,
        le=30.0,
        description="bumpless transfer time, s; the rig lengthens it to keep its torque rate",
    )
    user: str = Field(default="", max_length=100)


class ConfigAck(Message):
    """The rig's answer to a :class:`ConfigRequest`."""

    request_id: str
    accepted: bool
    reason: str = ""
    problem: ExerciseProblem | None = Field(
        default=None, description="a refused exercise: why, for a machine (code and numbers)"
    )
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
    faults: int = 0
    tick_errors: int = 0


class Status(Message):
    """Periodic health of a rig."""

    rig: str
    state: str
    session_id: str = ""
    seq: int
    t: float
    stop_reason: str = ""
    fault: str = Field(default="", description="the latched fault, until a reset")
    torque_off: bool = Field(default=False, description="motor power removed by the rig")
    params: dict[str, Any] = Field(default_factory=dict)
    exercise: Exercise | None = None
    loop: LoopStats
    arm: (
        tuple[Annotated[float, Field(gt=0.0, le=5.0)], Annotated[float, Field(gt=0.0, le=5.0)]]
        | None
    ) = Field(default=None, description="the arm's link lengths l1, l2, m (base at the origin)")
    kinematics: Literal["two-link", "xy"] = Field(
        default="two-link",
        description="'two-link': a planar arm (its links in arm); 'xy': a Cartesian gantry "
        "(its hand's reach in workspace)",
    )
    workspace: (
        tuple[
            Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)],
            Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)],
            Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)],
            Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)],
        ]
        | None
    ) = Field(
        default=None,
        description="an xy gantry's reach of the hand, x_lo, x_hi, y_lo, y_hi, m (base frame)",
    )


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
