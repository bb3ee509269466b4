"""Bodies of the session endpoints."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, field_validator

from controller.protocol import Exercise
from server.glossary import RADII, radius_description
from server.inputs import (
    NONBLANK_TEXT_PATTERN,
    RIG_ID_PATTERN,
    Id,
    Line,
    Name,
    Number,
    StrictBool,
)


class SessionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    patient_id: Id
    rig_id: Annotated[str, Name(64, pattern=RIG_ID_PATTERN)]
    exercise: Exercise = Field(default_factory=Exercise)
    start: StrictBool = True


class ExerciseDraft(BaseModel):
    """An exercise as the new-session form has it, before any check: the fields of
    :class:`~controller.protocol.Exercise` (m, rad, s), their types only; what is wrong with
    the values is the check's answer, not a 422."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Annotated[str, Line(32)] = "circle"
    center: tuple[Number, Number] = (0.0, 0.45)
    size: tuple[Number, Number] = (0.10, 0.10)
    angle: Number = 0.0
    period: Number = 8.0
    repetitions: Annotated[int, Strict()] | None = None
    duration: Number | None = None

    def exercise(self) -> Exercise:
        """The exercise these fields describe, built without the exercise's own check."""
        return Exercise.model_construct(**self.model_dump())


class ExerciseCheckIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    patient_id: Id
    rig_id: Annotated[str, Name(64, pattern=RIG_ID_PATTERN)]
    exercise: ExerciseDraft = Field(default_factory=ExerciseDraft)


class ExerciseProblemOut(BaseModel):
    """Why the exercise cannot run: ``code`` (the problem types' list,
    ``web/src/api/constants.ts`` EXERCISE_PROBLEMS), its ``title``, the rig's ``detail`` in
    words (SI units) and the numbers it rests on (m, m/s, s)."""

    code: str
    title: str
    detail: str
    values: dict[str, float | str]


class ExerciseCheckOut(BaseModel):
    feasible: bool = Field(description="the rig would take this exercise for this patient")
    problem: ExerciseProblemOut | None = Field(description="why not, when it would not")
    checked_against: Literal["rig", "nominal"] = Field(
        description="'rig': the rig's own reach, from its status; 'nominal': the product's "
        "nominal arm, while the rig has not been heard (it checks again when configured)"
    )


class SessionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: str
    patient_id: int
    patient_code: str | None = None
    patient_name: str | None = None
    rig_id: str
    exercise: dict[str, Any]
    params: dict[str, Any]
    state: str
    reason: str
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    first_seq: int | None
    last_seq: int | None
    samples_stored: int
    gaps_filled: int
    metrics: dict[str, Any] | None
    created_by: str
    counts_in_progress: bool = Field(
        default=False,
        description="whether the session counts for the patient's progress: the rule of the "
        "a_h recommendation (completed or stopped, with metrics, at least a minute long), "
        "which the patients list's trend follows too",
    )


class EventOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    kind: str
    seq: int
    t: float
    detail: str
    snapshot: dict[str, Any]
    received_at: datetime


class ParamChangeOut(BaseModel):
    """A live parameter change as the rig applied it: at sample ``seq``, rig time ``t`` (s,
    the clock of the session's samples), with ``a_h`` (m) and the changed values
    (``params["before"]``, ``params["after"]``)."""

    model_config = ConfigDict(from_attributes=True)
    seq: int
    t: float
    at: datetime
    a_h: float | None
    params: dict[str, Any]
    user: str
    reason: str
    radii_before: dict[str, float] | None = Field(
        default=None,
        description="a_h, a_i, a_r, a_t (m) in force just before the change (null if unknown)",
    )
    radii_after: dict[str, float] | None = Field(
        default=None, description="a_h, a_i, a_r, a_t (m) from the change on (null if unknown)"
    )


class NoteIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: str = Field(
        min_length=1,
        max_length=4000,
        description="the note, plain text (tabs and line breaks, no other control character)",
        json_schema_extra={"pattern": NONBLANK_TEXT_PATTERN},
    )

    @field_validator("text")
    @classmethod
    def _clean(cls, value: str) -> str:
        value = value.strip()
        if not value:
            raise ValueError("the note must not be blank")
        if any((ord(ch) < 32 and ch not in "\n\r\t") or ord(ch) == 127 for ch in value):
            raise ValueError("the note must not contain control characters")
        return value


class NoteOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    author: str
    text: str
    created_at: datetime


class SessionDetail(SessionOut):
    events: list[EventOut] = Field(default_factory=list)
    param_changes: list[ParamChangeOut] = Field(
        default_factory=list, description="every live parameter change, in order"
    )
    notes: list[NoteOut] | None = Field(
        default=None, description="therapists' notes (therapists and admins only)"
    )


class Reason(BaseModel):
    model_config = ConfigDict(extra="forbid")
    reason: Annotated[str, Line(500)] = ""


class CommandResult(BaseModel):
    accepted: bool
    reason: str
    state: str
    session: SessionOut | None = None


class OverviewCharts(BaseModel):
    """Chart series, two points per pixel bucket (its minimum and maximum)."""

    t: list[float] = Field(description="s from the session's first sample")
    error_cm: list[float] = Field(description="distance of the hand from the path, cm")
    force_n: list[float] = Field(description="magnitude of the patient's force, N")
    allowed_n: list[float] = Field(description="magnitude of the force allowed, N")
    k_p: list[float] = Field(description="restoring stiffness applied, N/m")


class OverviewTrace(BaseModel):
    """The hand's trace and the desired path in the rig's base frame (m)."""

    x: list[tuple[float, float]]
    x_des: list[tuple[float, float]]
    region: list[int] = Field(description="the outermost band of the samples each point covers")


class OverviewOut(BaseModel):
    """What the review page draws, in one answer."""

    t0: float = Field(description="rig time of the first sample, s")
    duration_s: float
    samples: int = Field(description="summary samples the overview was made from (50 Hz)")
    charts: OverviewCharts
    trace: OverviewTrace
    radii: dict[str, float] = Field(
        description="the radii at the session's end, m: "
        + "; ".join(radius_description(k).removesuffix(", m") for k in RADII)
    )
