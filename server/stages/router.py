"""Recovery stages with their radii, and the radii of any region parameters."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Query

from controller.law import BOUNDS, LawParams
from server.deps import DB, CurrentUser, PathId
from server.stages import service
from server.stages.models import Stage
from server.stages.schemas import RadiiOut, RegionsOut, StageOut

router = APIRouter(prefix="/api", tags=["stages"])

_DEFAULT = LawParams()


def _bounded(name: str, description: str) -> Any:
    """A query parameter defaulting to the law's value; its range (from ``BOUNDS``) shows in
    the OpenAPI document and is enforced by ``LawParams``, whose 422 names the parameter,
    the value and the allowed range."""
    bound = BOUNDS[name]
    unit = f" {bound.unit}" if bound.unit else ""
    return Query(
        default=getattr(_DEFAULT, name),
        description=f"{description}, in [{bound.low:g}, {bound.high:g}]{unit}",
        json_schema_extra={"minimum": bound.low, "maximum": bound.high},
    )


def _stage_out(stage: Stage) -> StageOut:
    params = service.stage_params(stage)
    return StageOut(
        id=stage.id,
        code=stage.code,
        name=stage.name,
        description=stage.description,
        position=stage.position,
        params=dict(stage.params),
        radii=RadiiOut.of(service.region_radii(params)),
    )


@router.get("/stages", response_model=list[StageOut])
def list_stages(_: CurrentUser, db: DB) -> list[StageOut]:
    """The recovery stages in order, each with its preset and the radii the rig uses."""
    return [_stage_out(stage) for stage in service.list_stages(db)]


@router.get("/stages/{stage_id}", response_model=StageOut)
def get_stage(stage_id: PathId, _: CurrentUser, db: DB) -> StageOut:
    return _stage_out(service.get_stage(db, stage_id))


@router.get("/regions", response_model=RegionsOut)
def regions(
    _: CurrentUser,
    a_h: float = _bounded("a_h", "radius of the human-dominant region H-DR, m"),
    a: float = _bounded("a", "steepness of the stiffness profile, 1/m²"),
    p: float = _bounded("p", "relative stiffness threshold that ends R-DR"),
    h_t: float = _bounded("h_t", "width of the transitional safety-stop subregion, m"),
    k1: float = _bounded("k1", "stiffness scale, N/m"),
    a_r_reading: Literal["paper", "exact"] = Query(
        default=_DEFAULT.a_r_reading,
        description="'paper' solves k_p/k1 = p as the paper did; 'exact' takes the exact root",
    ),
) -> RegionsOut:
    """The region radii of these parameters, as the rig computes them."""
    params = _DEFAULT.replace(a_h=a_h, a=a, p=p, h_t=h_t, k1=k1, a_r_reading=a_r_reading)
    radii = service.region_radii(params)
    return RegionsOut(**radii.as_dict(), params=service.region_params(params))
