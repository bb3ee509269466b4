"""Response bodies of the stage and region endpoints."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from controller.law import Radii


class RadiiOut(BaseModel):
    """Region radii (m), as ``controller.law.radii`` computes them for the rig."""

    a_h: float = Field(description="radius of the human-dominant region H-DR, m")
    a_i: float = Field(description="where the restoring stiffness peaks, m")
    a_r: float = Field(description="edge of the robot-dominant region R-DR, m")
    a_t: float = Field(description="edge of the transitional safety-stop subregion TS-SR, m")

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
