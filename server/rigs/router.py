"""Rigs as seen on Zenoh: online or offline, last seen, loop health, the reach of the hand
(a two-link arm's annulus or an xy gantry's rectangle)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from fastapi import APIRouter, Query, Request
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.models import User, sees_patients
from server.deps import DB, RigIdPath, Staff
from server.errors import not_found
from server.rigs.models import Rig
from server.sessions.models import SessionEvent, TherapySession

router = APIRouter(prefix="/api", tags=["rigs"])


#: Clearance a path keeps from the edges of the reachable workspace (m), as the rigs check it
#: (``controller.paths.trajectories.validate``).
PATH_MARGIN_M = 0.02


class Rectangle(BaseModel):
    """An axis-aligned rectangle in the base frame (m)."""

    model_config = ConfigDict(extra="forbid")
    x_lo_m: float = Field(description="least x, m")
    x_hi_m: float = Field(description="greatest x, m")
    y_lo_m: float = Field(description="least y, m")
    y_hi_m: float = Field(description="greatest y, m")


class RigGeometry(BaseModel):
    """Where a rig's hand reaches, in its base frame (m), and how a path must lie in it.

    ``two-link``: a planar arm; a path lies in the annulus
    ``reach_min_m + margin_m ≤ ‖x − base_m‖ ≤ reach_max_m − margin_m``.
    ``xy``: a Cartesian gantry (no links: the link fields are null); a path lies in
    ``workspace_m`` shrunk by ``margin_m`` on every side."""

    model_config = ConfigDict(extra="forbid")
    kinematics: Literal["two-link", "xy"] = Field(
        default="two-link",
        description="'two-link': a planar arm (links, annulus); 'xy': a Cartesian gantry "
        "(its rectangle in workspace_m)",
    )
    l1_m: float | None = Field(description="shoulder-to-elbow link length, m (null: xy)")
    l2_m: float | None = Field(description="elbow-to-handle link length, m (null: xy)")
    base_m: list[float] = Field(
        min_length=2,
        max_length=2,
        description="the shoulder joint (x, y) in the base frame, m (xy: the frame's origin)",
    )
    reach_min_m: float | None = Field(
        description="inner radius of the reachable annulus, |l1 − l2|, m (null: xy)"
    )
    reach_max_m: float | None = Field(
        description="outer radius of the reachable annulus, l1 + l2, m (null: xy)"
    )
    workspace_m: Rectangle | None = Field(
        default=None,
        description="an xy gantry's reach of the hand, m (null: two-link, or an xy rig that "
        "does not report it)",
    )
    margin_m: float = Field(description="clearance a path keeps from every edge, m")
    source: Literal["rig", "nominal"] = Field(
        description="'rig': reported by the rig; 'nominal': its status does not carry it (a "
        "two-link rig: the product's nominal arm; an xy rig: no rectangle, the rig alone "
        "checks a path)"
    )


def _rectangle(workspace: Any) -> Rectangle | None:
    """A reported ``(x_lo, x_hi, y_lo, y_hi)`` (m) as a :class:`Rectangle`, if it is one."""
    if not (isinstance(workspace, tuple | list) and len(workspace) == 4):
        return None
    x_lo, x_hi, y_lo, y_hi = (float(v) for v in workspace)
    if not (x_lo < x_hi and y_lo < y_hi):
        return None
    return Rectangle(x_lo_m=x_lo, x_hi_m=x_hi, y_lo_m=y_lo, y_hi_m=y_hi)


def geometry_of(status: Any) -> RigGeometry:
    """The kinematics and reach a rig reports in its status, else the product's nominal arm."""
    from controller.arm.planar2 import TwoLinkParams

    if status is not None and getattr(status, "kinematics", "two-link") == "xy":
        box = _rectangle(getattr(status, "workspace", None))
        return RigGeometry(
            kinematics="xy", l1_m=None, l2_m=None, base_m=[0.0, 0.0], reach_min_m=None,
            reach_max_m=None, workspace_m=box, margin_m=PATH_MARGIN_M,
            source="rig" if box is not None else "nominal",
        )  # fmt: skip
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


#: Event kinds the rigs' stops and faults come as (a fault is what ``/metrics`` counts as
#: ``rehab_loop_faults``: every one is listed, with a session or without).
STOP_EVENT_KINDS = ("safety_stop", "emergency_stop", "fault")


class RigStopOut(BaseModel):
    """One stop or fault a rig reported, newest first; no patient data (engineers read it)."""

    kind: str = Field(description="safety_stop, emergency_stop or fault")
    detail: str = Field(description="the rig's words, e.g. 'loop watchdog expired: torque off'")
    at: datetime = Field(description="when the server received it")
    session_id: str | None = Field(description="the session it happened in, if any")


@router.get("/rigs/{rig_id}/stops", response_model=list[RigStopOut])
def rig_stops(
    rig_id: RigIdPath, _: Staff, db: DB, limit: int = Query(default=20, ge=1, le=200)
) -> list[RigStopOut]:
    """The rig's latest stops and faults (its watchdogs' faults included, also outside a
    session), newest first."""
    if db.get(Rig, rig_id) is None:
        raise not_found("rig")
    rows = db.scalars(
        select(SessionEvent)
        .where(SessionEvent.rig_id == rig_id, SessionEvent.kind.in_(STOP_EVENT_KINDS))
        .order_by(SessionEvent.received_at.desc(), SessionEvent.id.desc())
        .limit(limit)
    )
    return [
        RigStopOut(kind=e.kind, detail=e.detail, at=e.received_at, session_id=e.session_id)
        for e in rows
    ]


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
