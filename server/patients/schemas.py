"""Request and response bodies of the patient endpoints."""

from __future__ import annotations

from datetime import date, datetime
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from pydantic.config import JsonDict
from pydantic.json_schema import SkipJsonSchema

from controller.law import BOUNDS
from controller.law.loop import NOMINAL_RATE_HZ, W_S_PER_PERIOD
from server.bootstrap import STAGE_FIELDS
from server.inputs import (
    BIRTH_PATTERN,
    EARLIEST_BIRTH,
    Id,
    IsoDate,
    Line,
    Name,
    Number,
    Text,
    line_schema_pattern,
    worded,
)
from server.stages.schemas import RadiiOut

Side = Literal["left", "right", "both"]
Source = Literal["stage", "patient"]

CODE_PATTERN = worded(r"^[A-Za-z0-9_-]+$", "may hold only letters, digits, '-' and '_' (no spaces)")

_A_H = BOUNDS["a_h"]
_A_H_RANGE: dict[str, Any] = {"minimum": _A_H.low, "maximum": _A_H.high}
_A_H_DESCRIPTION = (
    f"the patient's own H-DR radius, m, in [{_A_H.low:g}, {_A_H.high:g}]; null keeps the stage's"
)
#: A date of birth: ISO text, from 1900 on, not in the future (the last rule is in words only:
#: no pattern can follow the calendar).
BirthDate = Annotated[
    IsoDate,
    Field(
        description=f"YYYY-MM-DD, from {EARLIEST_BIRTH.isoformat()} to today",
        json_schema_extra={"pattern": BIRTH_PATTERN},
    ),
]
#: The least ``w_s`` the product's 1 kHz loop takes (``controller.law.loop.loop_problems``).
_LEAST_W_S = max(BOUNDS["w_s"].low, W_S_PER_PERIOD / NOMINAL_RATE_HZ)
#: The overrides' schema as the service checks it (``check_overrides``): only the stage's region
#: parameters but ``a_h``, each a number within its bound (``w_s`` also as the loop needs),
#: ``a_r_reading`` a choice.
OVERRIDES_SCHEMA: JsonDict = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        name: (
            {"enum": ["paper", "exact"]}
            if name == "a_r_reading"
            else {
                "type": "number",
                "minimum": _LEAST_W_S if name == "w_s" else BOUNDS[name].low,
                "maximum": BOUNDS[name].high,
            }
        )
        for name in STAGE_FIELDS
        if name != "a_h"
    },
}
_OVERRIDES_DESCRIPTION = (
    "other region parameters that replace the stage's: a, k1, p, h_t, beta, w_s, a_r_reading"
)


def _check_birth(value: date | None) -> date | None:
    if value is None:
        return None
    if value > date.today():
        raise ValueError(f"{value.isoformat()} is in the future")
    if value < EARLIEST_BIRTH:
        raise ValueError(f"{value.isoformat()} is before {EARLIEST_BIRTH.isoformat()}")
    return value


class PatientCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    code: Annotated[str, Name(32, pattern=CODE_PATTERN)]
    name: Annotated[str, Name(200, visible=True)] = Field(
        description="required, not blank; stripped; no text-direction controls or zero-width "
        "characters"
    )
    date_of_birth: BirthDate | None = None
    affected_side: Side = "left"
    diagnosis: Annotated[str, Line(500)] = ""
    notes: Annotated[str, Text(20000)] = ""
    stage_id: Id
    a_h: Number | None = Field(
        default=None, description=_A_H_DESCRIPTION, json_schema_extra=_A_H_RANGE
    )
    overrides: dict[str, Any] = Field(
        default_factory=dict, description=_OVERRIDES_DESCRIPTION, json_schema_extra=OVERRIDES_SCHEMA
    )

    _birth = field_validator("date_of_birth")(_check_birth)


#: Fields a PATCH may set to null (the others must carry a value when present).
NULLABLE = frozenset({"date_of_birth", "a_h"})
#: Fields that change the therapy's parameters: a change needs a reason (audit trail).
THERAPY_FIELDS = frozenset({"a_h", "stage_id", "overrides"})


#: A change of the therapy's parameters needs a reason that is not blank, as JSON Schema.
_REASON_NEEDED: JsonDict = {
    "required": ["reason"],
    "properties": {"reason": {"pattern": line_schema_pattern(500, required=True, visible=False)}},
}


class PatientUpdate(BaseModel):
    """A partial update: only the fields present change. ``overrides`` replaces the whole
    dict; ``a_h: null`` drops the patient's own H-DR radius."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"dependentSchemas": dict.fromkeys(THERAPY_FIELDS, _REASON_NEEDED)},
    )
    # Optional, but not nullable (null is refused below): the document shows no null.
    code: Annotated[str, Name(32, pattern=CODE_PATTERN)] | SkipJsonSchema[None] = None
    name: Annotated[str, Name(200, visible=True)] | SkipJsonSchema[None] = None
    date_of_birth: BirthDate | None = None
    affected_side: Side | SkipJsonSchema[None] = None
    diagnosis: Annotated[str, Line(500)] | SkipJsonSchema[None] = None
    notes: Annotated[str, Text(20000)] | SkipJsonSchema[None] = None
    stage_id: Id | SkipJsonSchema[None] = None
    a_h: Number | None = Field(
        default=None, description=_A_H_DESCRIPTION, json_schema_extra=_A_H_RANGE
    )
    overrides: dict[str, Any] | SkipJsonSchema[None] = Field(
        default=None, description=_OVERRIDES_DESCRIPTION, json_schema_extra=OVERRIDES_SCHEMA
    )
    reason: Annotated[str, Line(500)] = Field(
        default="",
        description="why; saved in the audit trail; required with a change of a_h, stage_id "
        "or overrides (the therapy's parameters)",
    )

    _birth = field_validator("date_of_birth")(_check_birth)

    @model_validator(mode="after")
    def _no_null_for_required(self) -> Self:
        for name in self.model_fields_set - NULLABLE - {"reason"}:
            if getattr(self, name) is None:
                raise ValueError(f"{name} cannot be null")
        therapy = sorted(self.model_fields_set & THERAPY_FIELDS)
        if therapy and not self.reason.strip():
            raise ValueError(
                f"reason is required with a change of {', '.join(therapy)} "
                "(it is kept in the audit trail)"
            )
        return self

    def changes(self) -> dict[str, Any]:
        """The fields the request sets, without ``reason``."""
        return {name: getattr(self, name) for name in self.model_fields_set - {"reason"}}


class EffectiveOut(BaseModel):
    """The region parameters a session of this patient runs with, and their radii."""

    params: dict[str, Any]
    radii: RadiiOut
    source: dict[str, Source] = Field(
        description="per parameter: from the stage preset or the patient's own value"
    )


class PatientOut(BaseModel):
    id: int
    code: str
    name: str
    date_of_birth: date | None
    affected_side: str
    diagnosis: str
    notes: str
    stage_id: int
    stage_code: str
    stage_name: str
    stage_description: str = Field(
        default="", description="what the stage means for the patient, as the stage stores it"
    )
    a_h: float | None
    overrides: dict[str, Any]
    archived: bool
    created_at: datetime
    updated_at: datetime
    effective: EffectiveOut


class LiveConfig(BaseModel):
    """What happened to a running session of the patient after a parameter change."""

    sent: bool = Field(description="a configuration request went to the rig")
    accepted: bool | None = Field(description="the rig's answer; null when not sent or no answer")
    reason: str


class PatientUpdated(PatientOut):
    live_config: LiveConfig


class RecommendationAnswer(BaseModel):
    """Approve or dismiss the recommendation the progress page shows: the client names the
    one it showed (``recommended_a_h``, m, and ``change``), so a stale page is refused."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    recommended_a_h: Number = Field(
        description="m, as in the progress answer", ge=_A_H.low, le=_A_H.high
    )
    change: Literal["widen", "narrow"]
    reason: Annotated[str, Line(500)] = Field(
        default="", description="optional; saved in the audit trail"
    )


class Dismissal(BaseModel):
    at: datetime
    username: str
    reason: str


class RecommendationOut(BaseModel):
    """The recommendation after the answer, and its dismissal (if dismissed)."""

    recommendation: dict[str, Any]
    dismissed: Dismissal | None
    patient: PatientUpdated | None = Field(
        default=None, description="the patient after an approval"
    )
