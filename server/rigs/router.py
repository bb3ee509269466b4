"""Rigs as seen on Zenoh: online or offline, last seen, loop health, the arm's geometry."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from fastapi import APIRouter, Request
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.models import User, sees_patients
from server.deps import DB, RigIdPath, Staff
from server.errors import not_found
from server.rigs.models import Rig
from server.sessions.models import TherapySession

router = APIRouter(prefix="/api", tags=["rigs"])


#: Clearance a path keeps from the edges of the reachable annulus (m), as the rigs check it
#: (``controller.sim.trajectories.validate``).
PATH_MARGIN_M = 0.02


class RigGeometry(BaseModel):
    """The planar arm of a rig in its base frame (m): a path must lie in the annulus
    ``reach_min_m + margin_m ≤ ‖x − base_m‖ ≤ reach_max_m − margin_m``."""

    l1_m: float = Field(description="shoulder-to-elbow link length, m")
    l2_m: float = Field(description="elbow-to-handle link length, m")
    base_m: list[float] = Field(
        min_length=2, max_length=2, description="the shoulder joint (x, y) in the base frame, m"
    )
    reach_min_m: float = Field(description="inner radius of the reachable annulus, |l1 − l2|")
    reach_max_m: float = Field(description="outer radius of the reachable annulus, l1 + l2")
    margin_m: float = Field(description="clearance a path keeps from both edges, m")
    source: Literal["rig", "nominal"] = Field(
        description="'rig': reported by the rig; 'nominal': the product's nominal arm, used "
        "while the rig's status does not carry its links"
    )


def geometry_of(status: Any) -> RigGeometry:
    """The arm a rig reports in its status, else the product's nominal arm."""
    from controller.arm.planar2 import TwoLinkParams

    arm = getattr(status, "arm", None) if status is not None else None
    source: Literal["rig", "nominal"] = "rig"
    if not (isinstance(arm, tuple | list) and len(arm) == 2 and min(arm) > 0):
        nominal = TwoLinkParams()
        arm, source = (nominal.l1, nominal.l2), "nominal"
    l1, l2 = float(arm[0]), float(arm[1])
    return RigGeometry(
        l1_m=l1, l2_m=l2, base_m=[0.0, 0.0], reach_min_m=abs(l1 - l2), reach_max_m=l1 + l2,
        margin_m=PATH_MARGIN_M, source=source,
    )  # fmt: skip


class RigOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: str
    name: str
    online: bool
    state: str
    first_seen: datetime
    last_seen: datetime | None
    health: dict[str, Any]
    session_id: str = ""
    session_patient: str = Field(
        default="",
        description="the patient of the rig's session, 'name (code)', for users who may read "
        "patient names (empty for engineers and when the rig has no session)",
    )
    session_started_at: datetime | None = Field(
        default=None, description="when the rig's session started (null without one)"
    )
    geometry: RigGeometry


_ROW_FIELDS = ("id", "name", "online", "state", "first_seen", "last_seen", "health")


def _with_session(out: RigOut, user: User, db: Session) -> RigOut:
    """``out`` with its session's start and, for ``user`` if allowed, its patient."""
    if not out.session_id:
        return out
    session = db.get(TherapySession, out.session_id)
    if session is not None:
        out.session_started_at = session.started_at or session.created_at
        if sees_patients(user):
            out.session_patient = f"{session.patient.name} ({session.patient.code})"
    return out


def _with_live(request: Request, row: Rig) -> RigOut:
    bridge = request.app.state.bridge
    live = bridge.live.get(row.id) if bridge is not None else None
    status = live.status if live is not None else None
    out = RigOut.model_validate(
        {**{k: getattr(row, k) for k in _ROW_FIELDS}, "geometry": geometry_of(status)}
    )
    if live is not None:
        out.online = live.online
        out.session_id = live.session_id
        if live.status is not None:
            out.state = live.status.state
            out.health = live.status.loop.model_dump() | {
                "seq": live.status.seq,
                "stop_reason": live.status.stop_reason,
            }
    return out


@router.get("/rigs", response_model=list[RigOut])
def list_rigs(request: Request, user: Staff, db: DB) -> list[RigOut]:
    rows = db.scalars(select(Rig).order_by(Rig.id))
    return [_with_session(_with_live(request, row), user, db) for row in rows]


@router.get("/rigs/{rig_id}", response_model=RigOut)
def get_rig(rig_id: RigIdPath, request: Request, user: Staff, db: DB) -> RigOut:
    row = db.get(Rig, rig_id)
    if row is None:
        raise not_found("rig")
    return _with_session(_with_live(request, row), user, db)
