"""Recovery stages and the region radii of a parameter set, computed by ``controller.law``
(the code the rig runs) and never re-derived here."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.law import LawParams, Radii, radii
from server.bootstrap import STAGE_FIELDS
from server.errors import not_found
from server.stages.models import Stage


def list_stages(db: Session) -> list[Stage]:
    """Every stage, in the order of recovery (``position``)."""
    return list(db.scalars(select(Stage).order_by(Stage.position, Stage.id)))


def get_stage(db: Session, stage_id: int) -> Stage:
    stage = db.get(Stage, stage_id)
    if stage is None:
        raise not_found(f"stage {stage_id}")
    return stage


def stage_params(stage: Stage) -> LawParams:
    """The stage's preset as validated law parameters (the rest keep the law's defaults)."""
    return LawParams(**stage.params)


def region_params(params: LawParams) -> dict[str, Any]:
    """The region parameters of ``params`` (those a stage preset carries), JSON-ready."""
    values = params.to_dict()
    return {name: values[name] for name in STAGE_FIELDS}


def region_radii(params: LawParams) -> Radii:
    """The radii the rig will use for ``params``."""
    return radii(params)
