"""A session's rig control: the rules of starting, stopping, emergency-stopping and
resetting through the rig, with the bridge's port, the request's unit of work and the audit
trail. The router (:mod:`server.sessions.router`) maps HTTP onto these and their answers
onto schemas; a rule broken is a :class:`~server.errors.DomainError` with the reason.

The rig is the authority on its own state: a stop is sent while its status runs the session
whatever the server's record says, a stop that reaches no rig still closes the session on
the server, and nothing waits on the rig with a database transaction open.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.law import radii
from controller.protocol import Exercise, RegionParams
from controller.protocol.messages import ExerciseProblem
from server.audit.service import record
from server.auth.models import User
from server.db import utcnow
from server.errors import DomainError
from server.patients.models import Patient
from server.patients.service import effective_params
from server.ports import BridgePort
from server.rigs.models import Rig
from server.rigs.reach import check_reach, exercise_refused, path_issue
from server.rigs.router import geometry_of
from server.sessions import service
from server.sessions.models import SessionState, TherapySession
from server.sessions.schemas import SessionCreate

#: s: a rig's status older than this no longer says what the rig runs.
STATUS_FRESH_S = 2.0

CommandKind = Literal["stop", "estop", "reset"]


@dataclass
class CommandOutcome:
    """What the rig confirmed of a command (``state`` ``"unreachable"`` when it did not
    answer) and the session it concerned, if any."""

    accepted: bool
    reason: str
    state: str
    session: TherapySession | None


def running_bridge(bridge: BridgePort | None) -> BridgePort:
    """The bridge, when it runs: a session needs a rig on the network (409 otherwise)."""
    if bridge is None or not bridge.running:
        raise DomainError(
            409, "the Zenoh bridge is not running: sessions need a rig on the network"
        )
    return bridge


def check_rig(db: Session, bridge: BridgePort | None, rig_id: str) -> None:
    """A session only for a rig the server knows (listed once its controller has been heard
    on the bus, or enrolled), and not for one that already runs a session: 404 / 409 with
    the reason, before anything is created."""
    heard = bridge is not None and rig_id in bridge.live
    if not heard and db.get(Rig, rig_id) is None:
        raise DomainError(
            404,
            f"rig {rig_id!r} is not known: a rig is listed (Rigs page) once its controller "
            "has connected to this server",
        )
    busy = running_on(db, rig_id)
    if busy is not None:
        since = busy.started_at.strftime("%H:%M") if busy.started_at else "earlier"
        raise DomainError(
            409, f"rig {rig_id} is busy with another session (running since {since}); stop it first"
        )


def create(
    db: Session, bridge: BridgePort | None, user: User, body: SessionCreate
) -> TherapySession:
    """Create a session for a patient on a rig with the patient's effective parameters
    (audited): 422 for a patient archived or unknown, 404 / 409 for a rig unknown or busy,
    422 for a path outside the rig's own reach with the patient's ``a_t``; with
    ``body.start``, configure the rig and start it (:func:`start`)."""
    patient = db.get(Patient, body.patient_id)
    if patient is None or patient.archived:
        raise DomainError(422, f"patient {body.patient_id} does not exist or is archived")
    check_rig(db, bridge, body.rig_id)
    params = effective_params(patient)
    check_reach(bridge, body.rig_id, body.exercise, radii(params).a_t)
    row = service.create_session(
        db, patient, body.rig_id, body.exercise, params.to_dict(), user.username
    )
    record(
        db,
        user,
        "session_created",
        entity="session",
        entity_id=row.id,
        new={
            "patient_id": patient.id,
            "rig_id": body.rig_id,
            "exercise": body.exercise.model_dump(),
            "a_h": params.a_h,
        },
    )
    if body.start:
        start(db, bridge, row, user, created_here=True)
    return row


def start(
    db: Session,
    bridge: BridgePort | None,
    row: TherapySession,
    user: User,
    *,
    created_here: bool = False,
) -> None:
    """Configure the rig and start it. The session and its audit rows are committed first,
    so no database transaction stays open while the rig is asked (up to 2 × 3 s). A refusal
    or silence answers 409 with the reason and leaves the session never started: a session
    prepared earlier stays ``created`` (to be started once the rig is ready), one this very
    request created is ``cancelled`` with the reason; either way the attempt is audited."""
    port = running_bridge(bridge)
    params = row.params
    region = RegionParams(**{k: v for k, v in params.items() if k in RegionParams.model_fields})
    db.commit()

    def fail(reason: str, message: str, problem: ExerciseProblem | None = None) -> DomainError:
        if created_here:
            row.state, row.ended_at = SessionState.CANCELLED.value, utcnow()
            row.reason = f"not started: {reason}"
        record(db, user, "session_start_failed", entity="session", entity_id=row.id,
               new={"rig_id": row.rig_id}, reason=reason)  # fmt: skip
        db.commit()
        return (
            DomainError(409, message)
            if problem is None
            else exercise_refused(409, message, problem)
        )

    try:
        ack = port.configure(
            row.rig_id,
            params=region,
            exercise=Exercise(**row.exercise),
            session_id=row.id,  # the rig starts only the session it was configured for
            reason=f"session {row.id}",
            user=user.username,
        )
        if not ack.accepted:
            raise fail(
                f"rig refused: {ack.reason}",
                f"rig {row.rig_id} refused the configuration: {ack.reason}",
                ack.problem,
            )
        started = port.command(row.rig_id, "start", row.id)
    except TimeoutError as exc:
        raise fail(
            "rig did not answer", f"rig {row.rig_id} did not answer ({exc}); is it online?"
        ) from exc
    if not started.accepted:
        raise fail(
            f"rig refused: {started.reason}", f"rig {row.rig_id} refused to start: {started.reason}"
        )
    row.state, row.started_at, row.first_seq = (
        SessionState.RUNNING.value,
        utcnow(),
        started.first_seq,
    )
    port.track_session(row.id, row.rig_id, started.first_seq)
    record(
        db,
        user,
        "session_started",
        entity="session",
        entity_id=row.id,
        new={"rig_id": row.rig_id, "first_seq": started.first_seq},
    )


def answers(bridge: BridgePort | None, rig_id: str, session_id: str, running: bool = False) -> bool:
    """The rig's latest status is recent (:data:`STATUS_FRESH_S`) and still names this
    session (and, with ``running``, runs it)."""
    live = bridge.live.get(rig_id) if bridge is not None else None
    status = live.status if live is not None else None
    recent = live is not None and time.monotonic() - live.last_status < STATUS_FRESH_S
    if not recent or status is None or status.session_id != session_id:
        return False
    return not running or status.state == "running"


def running_on(db: Session, rig_id: str) -> TherapySession | None:
    """The session the server records running on ``rig_id`` (the newest), if any."""
    query = select(TherapySession).where(
        TherapySession.rig_id == rig_id, TherapySession.state == SessionState.RUNNING.value
    )
    return db.scalars(query.order_by(TherapySession.started_at.desc()).limit(1)).first()


def command(
    db: Session,
    bridge: BridgePort | None,
    user: User,
    rig_id: str,
    kind: CommandKind,
    session: TherapySession | None,
    reason: str,
    via: dict[str, Any] | None = None,
) -> CommandOutcome:
    """Send a command to the rig and answer with what the rig confirmed.

    No transaction is open while waiting on the rig. Every attempt is audited, also one
    the rig did not answer. A stop or emergency stop that reaches no rig (offline, hung)
    still closes the running session on the server (``aborted``, with the reason) and then
    answers 409; a stop the rig refuses because it has no such session (it restarted) does
    the same. A confirmed stop ends the session ``stopped`` at once, an emergency stop
    ``aborted``: the answer never shows a stale ``running``.
    """
    if session is None and kind in ("stop", "estop"):
        session = running_on(db, rig_id)
    db.commit()  # end the read transaction: nothing is held while waiting on the rig
    ack = None
    error = ""
    if bridge is None or not bridge.running:
        error = "the Zenoh bridge is not running"
    else:
        try:
            ack = bridge.command(rig_id, kind, session.id if session else "")
        except TimeoutError as exc:
            error = f"rig {rig_id} did not answer ({exc})"
    action = {"stop": "session_stopped", "estop": "emergency_stop", "reset": "rig_reset"}[kind]
    record(
        db,
        user,
        action,
        entity="session" if session else "rig",
        entity_id=session.id if session else rig_id,
        new={
            "accepted": ack.accepted if ack is not None else False,
            "state": ack.state if ack is not None else "unreachable",
            "rig_id": rig_id,
        }
        | ({"error": error} if error else {})
        | (via or {}),
        reason=reason,
    )
    who = f"{'emergency stop' if kind == 'estop' else 'stop'} by {user.username}"
    closing = session is not None and kind in ("stop", "estop")
    if ack is None or (closing and kind == "stop" and not ack.accepted):
        closed = False
        if closing and session is not None:
            why = error or f"the rig has no such session ({ack.reason if ack else ''})"
            closed = service.close_on_server(session, SessionState.ABORTED, f"{who}; {why}")
            if closed and bridge is not None and not answers(bridge, rig_id, session.id):
                # A rig that is gone: stop recording at the newest sample received. One that
                # still reports this session (slow, flooded) keeps being recorded until its
                # own end arrives, so nothing it still holds is lost.
                bridge.abandon(session.id)
            if closed:
                record(db, user, "session_aborted", entity="session", entity_id=session.id,
                       new={"state": session.state}, reason=session.reason)  # fmt: skip
        db.commit()
        if ack is None:
            tail = " The session was closed on the server as aborted." if closed else ""
            raise DomainError(409, f"{error}; is it online?{tail}")
    elif closing and session is not None and ack.accepted:
        last = ack.last_seq if ack.last_seq is not None else None
        if kind == "stop":
            ended = service.close_on_server(
                session, SessionState.STOPPED, reason or f"stopped by {user.username}"
            )
        else:
            ended = service.close_on_server(session, SessionState.ABORTED, who)
        if ended:
            session.last_seq = last if session.last_seq in (None, -1) else session.last_seq
            session.ended_at = session.ended_at or utcnow()
    return CommandOutcome(
        accepted=ack.accepted if ack is not None else False,
        reason=ack.reason if ack is not None else error,
        state=ack.state if ack is not None else "unreachable",
        session=session,
    )


def cancel(db: Session, row: TherapySession, user: User, reason: str) -> None:
    """Cancel a session that was created but never started (``cancelled``, audited)."""
    if row.state != SessionState.CREATED.value:
        raise DomainError(409, f"session is {row.state}; only a created session can be cancelled")
    row.state, row.ended_at = SessionState.CANCELLED.value, utcnow()
    row.reason = reason or f"cancelled by {user.username}"
    record(db, user, "session_cancelled", entity="session", entity_id=row.id,
           old={"state": SessionState.CREATED.value}, new={"state": row.state},
           reason=reason)  # fmt: skip


def check_exercise(
    db: Session, bridge: BridgePort | None, patient_id: int, rig_id: str, exercise: Exercise
) -> tuple[ExerciseProblem | None, Literal["rig", "nominal"]]:
    """What keeps ``exercise`` (built without its own check) off ``rig_id`` for the patient
    (their ``a_t``), as the rig itself would check it: the values, the session's length,
    the rig's own reach (from its status; the product's nominal arm while it has not been
    heard) and the path's speed. ``None`` when it can run; and what it was checked against.
    422 for a patient archived or unknown."""
    patient = db.get(Patient, patient_id)
    if patient is None or patient.archived:
        raise DomainError(422, f"patient {patient_id} does not exist or is archived")
    live = bridge.live.get(rig_id) if bridge is not None else None
    geometry = geometry_of(live.status if live is not None else None)
    a_t = radii(effective_params(patient)).a_t
    return path_issue(exercise, geometry, a_t), geometry.source
