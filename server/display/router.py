"""The patient's screen: pair and unpair a screen with a rig (therapists), claim a pairing
code (the screen), and the display-only stream (the screen's capability, nothing else)."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from server.audit.service import record
from server.deps import DB, RigIdPath, Therapist
from server.display.capability import HEADER, Pairings, verify
from server.display.progress import Progress
from server.display.stored import StoredPairings
from server.errors import DomainError
from server.inputs import TEXT_SCHEMA_PATTERN, Line
from server.media import EVENT_STREAM
from server.ports import bridge_of
from server.rigs.models import Rig
from server.sessions.models import TherapySession
from server.sessions.router import state_of_flags
from server.sessions.service import summary_samples
from server.viewer.geometry import path_points
from server.viewer.hub import radii_of

router = APIRouter(prefix="/api/display", tags=["display"])

#: How long (s) the screen keeps the end-of-session summary before it shows nothing.
SUMMARY_S = 60.0
#: The stream's tick (s): what is new since the last tick is sent (the live page's rate).
TICK_S = 0.05
#: With nothing new, a frame at least this often (s): the screen knows the link is alive.
HEARTBEAT_S = 0.5


class PairIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    reason: Annotated[str, Line(500)] = ""


class PairOut(BaseModel):
    rig_id: str
    pairing: str = Field(description="the pairing's id (the audit trail names it)")
    code: str = Field(description="8 characters to type on the screen, once, within 10 min")
    code_expires_in_s: float
    link: str = Field(description="the screen's page; the capability is after '#'")
    token: str = Field(description="the display-only capability (X-Display-Capability)")
    expires_in_s: float


class PairedOut(BaseModel):
    rig_id: str
    screens: int = Field(description="screens paired with the rig now")
    expires_in_s: float | None = None


class UnpairOut(BaseModel):
    rig_id: str
    unpaired: int


class ClaimIn(BaseModel):
    model_config = ConfigDict(extra="forbid")  # the document's truth: nothing else is read
    code: str = Field(
        min_length=1, max_length=32, json_schema_extra={"pattern": TEXT_SCHEMA_PATTERN}
    )


class ClaimOut(BaseModel):
    rig_id: str
    token: str
    expires_in_s: float


def pairings_of(request: Request) -> Pairings:
    """The app's pairings (made on first use, signed with the app's secret key)."""
    state = request.app.state
    pairings: Pairings | None = getattr(state, "display_pairings", None)
    if pairings is None:  # in the database: every API replica knows them (display/stored.py)
        pairings = StoredPairings(state.settings.secret_key.get_secret_value(), db=state.db)
        state.display_pairings = pairings
    return pairings


def _rig_known(request: Request, db: DB, rig_id: str) -> None:
    bridge = bridge_of(request)
    heard = bridge is not None and rig_id in bridge.live
    if not heard and db.get(Rig, rig_id) is None:
        raise DomainError(404, f"no rig {rig_id!r} is known to this server")


@router.post("/{rig_id}/pair", response_model=PairOut, status_code=201)
def pair(
    rig_id: RigIdPath, request: Request, user: Therapist, db: DB, body: PairIn | None = None
) -> PairOut:
    """Pair a screen facing the patient with ``rig_id``: a link (the capability after
    ``#``, never sent to the server as part of the address) and a pairing code. Audited."""
    _rig_known(request, db, rig_id)
    p, token = pairings_of(request).pair(rig_id, user.username, within=db)
    now = time.time()
    record(
        db,
        user,
        "display.pair",
        entity="rig",
        entity_id=rig_id,
        new={"pairing": p.id, "expires_in_s": round(p.expires - now)},
        reason=(body.reason if body else "") or "the patient's screen, paired from the live page",
    )
    db.commit()
    return PairOut(
        rig_id=rig_id,
        pairing=p.id,
        code=f"{p.code[:4]}-{p.code[4:]}",
        code_expires_in_s=round(p.code_expires - now, 1),
        link=f"/display/{rig_id}#cap={token}",
        token=token,
        expires_in_s=round(p.expires - now, 1),
    )


@router.get("/{rig_id}/pair", response_model=PairedOut)
def paired(rig_id: RigIdPath, request: Request, user: Therapist) -> PairedOut:
    """How many screens are paired with ``rig_id``."""
    live = pairings_of(request).of_rig(rig_id)
    left = max((p.expires for p in live), default=None)
    return PairedOut(
        rig_id=rig_id,
        screens=len(live),
        expires_in_s=round(left - time.time(), 1) if left is not None else None,
    )


@router.delete("/{rig_id}/pair", response_model=UnpairOut)
def unpair(rig_id: RigIdPath, request: Request, user: Therapist, db: DB) -> UnpairOut:
    """Unpair every screen of ``rig_id``: their streams end within one tick and their
    capabilities are refused from then on. Audited."""
    gone = pairings_of(request).unpair(rig_id, within=db)
    record(
        db,
        user,
        "display.unpair",
        entity="rig",
        entity_id=rig_id,
        old={"pairings": [p.id for p in gone]},
        reason="the patient's screen, unpaired from the live page",
    )
    db.commit()
    return UnpairOut(rig_id=rig_id, unpaired=len(gone))


@router.post("/claim", response_model=ClaimOut)
def claim(body: ClaimIn, request: Request, db: DB) -> ClaimOut:
    """A screen types its pairing code and gets its display-only capability. Audited."""
    p, token = pairings_of(request).claim(body.code, within=db)
    record(
        db,
        None,
        "display.claim",
        entity="rig",
        entity_id=p.rig,
        new={"pairing": p.id, "paired_by": p.by},
        reason="a screen claimed its pairing code",
    )
    db.commit()
    return ClaimOut(rig_id=p.rig, token=token, expires_in_s=round(p.expires - time.time(), 1))


@router.get(
    "/{rig_id}/stream",
    response_class=StreamingResponse,
    responses=EVENT_STREAM,
)
async def stream(rig_id: RigIdPath, request: Request) -> StreamingResponse:
    """Server-sent events for the patient's screen, with the ``X-Display-Capability``
    header (no sign-in). ``data:`` JSON with a ``type``: ``scene`` (the path once around,
    ``closed``, the radii ``a_h, a_r, a_t`` in m, the patient's first name), ``frame`` every
    50 ms with new samples (``t, x, x_des, region``, the rig ``state``, ``repetitions``
    done and asked for, ``time_left`` s), at least every 0.5 s without; ``summary`` once a
    session ends (``in_free_s, total_s, repetitions``); ``unpaired`` or ``expired`` last.
    Nothing else of the patient or the session is sent."""
    claims = verify(pairings_of(request).secret, request.headers.get(HEADER, ""), rig_id)
    pairings = pairings_of(request)
    if not await pairings.alive(claims.pairing, rig_id):
        raise DomainError(401, "display capability refused: this screen was unpaired")
    return StreamingResponse(
        _events(request, pairings, claims.pairing, claims.expires, rig_id),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )


def _data(payload: dict[str, Any]) -> str:
    return f"data: {json.dumps(payload, separators=(',', ':'))}\n\n"


def _session_facts(request: Request, session_id: str) -> tuple[str, Any]:
    """The patient's first name and the session's stored 50 Hz samples (a screen opened
    mid-session counts the repetitions and time in the free band from the start)."""
    with request.app.state.db.sessions() as db:
        row = db.get(TherapySession, session_id)
        name = row.patient.name if row is not None and row.patient is not None else ""
        stored = summary_samples(db, session_id)
        db.rollback()
    return (name.split()[0] if name.split() else ""), stored


class _Follow:
    """The session a screen follows: its progress and what its scene was."""

    def __init__(self, session_id: str, status: Any, name: str, stored: Any) -> None:
        self.session_id = session_id
        ex = status.exercise
        points, closed = path_points(ex)
        self.points = points
        self.progress = Progress(
            points, closed, ex.period, repetitions=ex.repetitions, duration=ex.duration
        )
        if stored is not None and len(stored):
            self.progress.feed(stored)
        self.first_name = name
        self.scene_key: Any = None

    def scene(self, status: Any) -> dict[str, Any] | None:
        """The scene message when the radii changed since the last one sent (else None)."""
        a_h, a_r, a_t = radii_of(status.params)
        key = (round(a_h, 5), round(a_r, 5), round(a_t, 5))
        if key == self.scene_key:
            return None
        self.scene_key = key
        return {
            "type": "scene",
            "path": [[round(float(x), 5), round(float(y), 5)] for x, y in self.points],
            "closed": self.progress.closed,
            "a_h": key[0],
            "a_r": key[1],
            "a_t": key[2],
            "first_name": self.first_name,
        }

    def summary(self) -> dict[str, Any]:
        p = self.progress
        return {
            "type": "summary",
            "in_free_s": round(p.in_free, 1),
            "total_s": round(p.total, 1),
            "repetitions": p.done,
            "of": p.repetitions,
            "show_s": SUMMARY_S,
        }


async def _events(
    request: Request, pairings: Pairings, pairing: str, expires: float, rig_id: str
) -> AsyncIterator[str]:
    """The screen's stream: only what it draws, ending when the pairing does."""
    bridge = bridge_of(request)
    follow: _Follow | None = None
    sampled: tuple[int, str] | None = None  # (seq, rig state) of the newest sample sent
    last_sent = 0.0
    yield ": paired\n\n"
    while not await request.is_disconnected():
        now = time.time()
        if not await pairings.alive(pairing, rig_id, now):
            kind = "expired" if now >= expires else "unpaired"
            yield _data({"type": kind})
            return
        live = bridge.live.get(rig_id) if bridge is not None else None
        status = live.status if live is not None else None
        state = status.state if status is not None else "unknown"
        # The rig's state at its newest word: a sample's flags, unless a status came after
        # it (a 5 Hz status saying "running" must not undo the stop the samples show).
        if sampled is not None and (status is None or status.seq <= sampled[0]):
            state = sampled[1]
        session_id = status.session_id if status is not None else ""
        if bridge is not None and follow is not None and session_id != follow.session_id:
            samples = bridge.live_samples(rig_id, follow.progress.last_seq, follow.session_id)
            follow.progress.feed(samples)
            yield _data(follow.summary())
            follow = None
        if (
            follow is None
            and session_id
            and state == "running"
            and status is not None
            and status.exercise is not None
        ):
            name, stored = await run_in_threadpool(_session_facts, request, session_id)
            follow = _Follow(session_id, status, name, stored)
        out: dict[str, Any] = {"type": "frame", "state": state, "session": follow is not None}
        if bridge is not None and follow is not None and status is not None:
            scene = follow.scene(status)
            if scene is not None:
                yield _data(scene)
            samples = bridge.live_samples(rig_id, follow.progress.last_seq, follow.session_id)
            if samples.size:
                follow.progress.feed(samples)
                sampled = (int(samples["seq"][-1]), state_of_flags(int(samples["flags"][-1])))
                out["state"] = sampled[1]
                out["t"] = [round(float(v), 4) for v in samples["t"]]
                out["x"] = [[round(float(a), 5), round(float(b), 5)] for a, b in samples["x"]]
                out["x_des"] = [
                    [round(float(a), 5), round(float(b), 5)] for a, b in samples["x_des"]
                ]
                out["region"] = [int(r) for r in samples["region"]]
            p = follow.progress
            out["repetitions"] = p.done
            out["of"] = p.repetitions
            left = p.time_left()
            out["time_left"] = round(left, 1) if left is not None else None
            out["elapsed"] = round(p.tau, 1)
        if "t" in out or now - last_sent >= HEARTBEAT_S:
            last_sent = now
            yield _data(out)
        await asyncio.sleep(TICK_S)
