"""Response bodies of the stage and region endpoints."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from controller.law import Radii
from server.glossary import radius_description


class RadiiOut(BaseModel):
    """Region radii (m), as ``controller.law.radii`` computes them for the rig."""

    a_h: float = Field(description=radius_description("a_h"))
    a_i: float = Field(description=radius_description("a_i"))
    a_r: float = Field(description=radius_description("a_r"))
    a_t: float = Field(description=radius_description("a_t"))

    @classmethod
    def of(cls, radii: Radii) -> RadiiOut:
        return cls(**radii.as_dict())


class StageOut(BaseModel):
    id: int
    code: str
    name: str
    description: str
    position: int
    params: dict[str, Any] = Field(description="the stage's region parameters (SI units)")
    radii: RadiiOut


class RegionsOut(RadiiOut):
    params: dict[str, Any] = Field(description="the region parameters the radii were computed for")
