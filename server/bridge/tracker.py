"""The rig is the authority on its own sessions: what the server may conclude about a
running session from what reaches it, as one explicit state machine. Pure logic, no I/O
(:mod:`server.bridge.service` feeds it and carries out its actions).

The rules, all here:

* the server never closes, stops or fails a session on a claim alone (an ending event, a
  sample flagged stopped) while the rig's own status says it runs the session: a claim is
  held (``CLAIMED``) until a status of the rig built after it says whether the session still
  runs (the claim is refused, counted as ``event-contradicts-status``) or not (applied);
* "not running" is believed only once no status that runs the session has come for
  :data:`SETTLE_S` (one status that says otherwise among the rig's own, five a second, is
  not enough: it may be forged);
* a claim ahead of the rig's own sequence (:class:`server.bridge.guard.SequenceClock`) is
  refused at once (``seq-ahead``);
* a claim about a session of another rig is refused at once (``unknown-session``): a rig
  speaks for its own sessions only, and its status says nothing about another's;
* a rig silent (no status, no telemetry) for longer than the grace ends its sessions,
  ``aborted``; a liveliness token is no sign of life;
* a session the server has ended that the rig's status still runs, after the end the server
  recorded, is a dispute: the server stops the rig and tells the therapist (``DISPUTED``).

:data:`TRANSITIONS` is the whole machine: ``(phase, signal) → (next phase, action)``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

#: Samples a status may lead a claim it raced with and still not contradict it (the status
#: was built as the session ended, before the rig's loop saw the end).
RACE = 50
#: Sessions whose phase is remembered after they end (a late status, a dispute).
REMEMBER = 1000
#: s without a status that runs a session before a status that does not is believed (two
#: and a half of the rig's status periods).
SETTLE_S = 0.5


class Phase(StrEnum):
    RUNNING = "running"  # the server records it running, and nothing says otherwise
    CLAIMED = "claimed"  # an end was reported; the rig's status has not confirmed it yet
    ENDED = "ended"  # closed on the server
    DISPUTED = "disputed"  # closed on the server, yet the rig runs it: being stopped


class Signal(StrEnum):
    """What reached the server, classified against the rig's own sequence and status."""

    CLAIM_FOREIGN = "claim about a session of another rig"
    CLAIM_AHEAD = "claim ahead of the rig's sequence"
    CLAIM_CONTRADICTED = "claim the rig's latest status contradicts"
    CLAIM_UNCONFIRMED = "claim newer than the rig's latest status"
    CLAIM_CONFIRMED = "claim the rig's latest status confirms"
    STATUS_RUNS = "status runs the session after the claim or the server's end"
    STATUS_RUNS_BEFORE = "status runs the session, built before the claim or end"
    STATUS_OTHER = "status does not run the session"
    LOST = "rig silent for longer than the grace"
    SERVER_ENDED = "the server closed the session"


class Action(StrEnum):
    NONE = "none"
    HOLD = "hold the claim until the rig's status says"
    APPLY = "apply the held claims (and this one)"
    REFUSE_FOREIGN = "refuse: unknown-session"
    REFUSE_AHEAD = "refuse: seq-ahead"
    REFUSE_CONTRADICTED = "refuse: event-contradicts-status"
    ABORT_LOST = "abort: lost contact"
    STOP_RIG = "stop the rig and tell the therapist"


P, S, A = Phase, Signal, Action
#: ``(phase, signal) → (next phase, action)``; a pair not listed leaves the phase as it is
#: and does nothing.
TRANSITIONS: dict[tuple[Phase, Signal], tuple[Phase, Action]] = {
    (P.RUNNING, S.CLAIM_AHEAD): (P.RUNNING, A.REFUSE_AHEAD),
    (P.RUNNING, S.CLAIM_CONTRADICTED): (P.RUNNING, A.REFUSE_CONTRADICTED),
    (P.RUNNING, S.CLAIM_UNCONFIRMED): (P.CLAIMED, A.HOLD),
    (P.RUNNING, S.CLAIM_CONFIRMED): (P.RUNNING, A.APPLY),  # ENDED once the bridge closes it
    (P.RUNNING, S.LOST): (P.ENDED, A.ABORT_LOST),
    (P.RUNNING, S.SERVER_ENDED): (P.ENDED, A.NONE),
    (P.CLAIMED, S.CLAIM_AHEAD): (P.CLAIMED, A.REFUSE_AHEAD),
    (P.CLAIMED, S.CLAIM_CONTRADICTED): (P.CLAIMED, A.REFUSE_CONTRADICTED),
    (P.CLAIMED, S.CLAIM_UNCONFIRMED): (P.CLAIMED, A.HOLD),
    (P.CLAIMED, S.CLAIM_CONFIRMED): (P.RUNNING, A.APPLY),
    (P.CLAIMED, S.STATUS_RUNS): (P.RUNNING, A.REFUSE_CONTRADICTED),
    (P.CLAIMED, S.STATUS_RUNS_BEFORE): (P.CLAIMED, A.NONE),
    (P.CLAIMED, S.STATUS_OTHER): (P.RUNNING, A.APPLY),
    (P.CLAIMED, S.LOST): (P.ENDED, A.ABORT_LOST),
    (P.CLAIMED, S.SERVER_ENDED): (P.ENDED, A.NONE),  # the held claims wait for a status
    (P.ENDED, S.CLAIM_AHEAD): (P.ENDED, A.REFUSE_AHEAD),
    (P.ENDED, S.CLAIM_CONTRADICTED): (P.ENDED, A.REFUSE_CONTRADICTED),
    (P.ENDED, S.CLAIM_UNCONFIRMED): (P.ENDED, A.HOLD),
    (P.ENDED, S.CLAIM_CONFIRMED): (P.ENDED, A.APPLY),  # recorded; the state is final
    (P.ENDED, S.STATUS_RUNS): (P.DISPUTED, A.STOP_RIG),
    (P.ENDED, S.STATUS_OTHER): (P.ENDED, A.APPLY),
    (P.DISPUTED, S.CLAIM_AHEAD): (P.DISPUTED, A.REFUSE_AHEAD),
    (P.DISPUTED, S.CLAIM_CONTRADICTED): (P.DISPUTED, A.REFUSE_CONTRADICTED),
    (P.DISPUTED, S.CLAIM_UNCONFIRMED): (P.DISPUTED, A.HOLD),
    (P.DISPUTED, S.CLAIM_CONFIRMED): (P.DISPUTED, A.APPLY),
    (P.DISPUTED, S.STATUS_RUNS): (P.DISPUTED, A.STOP_RIG),  # asked again (rate-limited)
    (P.DISPUTED, S.STATUS_OTHER): (P.ENDED, A.APPLY),
    (P.DISPUTED, S.LOST): (P.ENDED, A.NONE),
} | {(phase, S.CLAIM_FOREIGN): (phase, A.REFUSE_FOREIGN) for phase in P}


def step(phase: Phase, signal: Signal) -> tuple[Phase, Action]:
    """One transition of :data:`TRANSITIONS`."""
    return TRANSITIONS.get((phase, signal), (phase, Action.NONE))


@dataclass(frozen=True)
class RigView:
    """The rig's newest status, as far as a session is concerned."""

    session_id: str
    state: str
    seq: int

    def runs(self, session_id: str) -> bool:
        return self.session_id == session_id and self.state == "running"


def classify_claim(
    session_id: str, seq: int, ahead: bool, view: RigView | None, unsettled: bool = False
) -> Signal:
    """A claim that ``session_id`` ended or stopped at sample ``seq``: ``ahead`` when it
    leads the rig's own sequence (``SequenceClock.ahead``); ``view`` the rig's newest
    status (``None``: none heard yet); ``unsettled`` when a status that runs the session
    came less than :data:`SETTLE_S` ago."""
    if ahead:
        return Signal.CLAIM_AHEAD
    if view is None:
        return Signal.CLAIM_UNCONFIRMED
    if not view.runs(session_id):
        return Signal.CLAIM_UNCONFIRMED if unsettled else Signal.CLAIM_CONFIRMED
    if view.seq > seq + RACE:
        return Signal.CLAIM_CONTRADICTED
    return Signal.CLAIM_UNCONFIRMED


def classify_status(
    session_id: str, view: RigView, since: int | None, unsettled: bool = False
) -> Signal:
    """A status of the session's rig; ``since``: the sequence number after which a status
    that runs the session says the rig really runs it (the oldest held claim, or the end
    the server recorded; ``None``: nothing to contradict); ``unsettled``: a status that
    runs the session came less than :data:`SETTLE_S` ago (this one is not believed yet)."""
    if not view.runs(session_id):
        return Signal.STATUS_RUNS_BEFORE if unsettled else Signal.STATUS_OTHER
    if since is not None and view.seq > since + RACE:
        return Signal.STATUS_RUNS
    return Signal.STATUS_RUNS_BEFORE


@dataclass
class Claim:
    """An end or stop reported for a session at sample ``seq``; ``payload`` is what the
    bridge applies if the rig confirms it (the event, or the flagged sample)."""

    seq: int
    payload: Any = None


@dataclass
class Tracked:
    rig_id: str
    phase: Phase = Phase.RUNNING
    held: list[Claim] = field(default_factory=list)
    end_seq: int | None = None  # the end the server recorded (ENDED, DISPUTED)


@dataclass
class Outcome:
    """What the bridge must do: ``action``; the claims it concerns (to apply or refuse)."""

    action: Action
    claims: list[Claim] = field(default_factory=list)
    phase: Phase = Phase.RUNNING


class SessionTracker:
    """Every session the bridge records (and the last :data:`REMEMBER` that ended)."""

    def __init__(self) -> None:
        self.sessions: OrderedDict[str, Tracked] = OrderedDict()

    def phase(self, session_id: str) -> Phase | None:
        t = self.sessions.get(session_id)
        return t.phase if t is not None else None

    def follow(
        self, session_id: str, rig_id: str, phase: Phase = Phase.RUNNING, end_seq: int | None = None
    ) -> None:
        """Start following a session (a start the rig acknowledged, or one loaded from the
        database: ``ENDED`` with the end the server recorded)."""
        t = self.sessions.get(session_id)
        if t is None or t.rig_id != rig_id:
            self.sessions[session_id] = Tracked(rig_id, phase, end_seq=end_seq)
        elif phase is Phase.RUNNING and t.phase is not Phase.RUNNING:
            t.phase, t.end_seq = Phase.RUNNING, None  # resumed (the rig still ran it)
        self._forget()

    def _forget(self) -> None:
        """Drop the oldest ended sessions beyond :data:`REMEMBER`."""
        extra = len(self.sessions) - REMEMBER
        if extra > 0:
            ended = [sid for sid, t in self.sessions.items() if t.phase is Phase.ENDED]
            for sid in ended[:extra]:
                del self.sessions[sid]

    def _step(self, t: Tracked, signal: Signal) -> Action:
        t.phase, action = step(t.phase, signal)
        return action

    def claim(
        self,
        rig_id: str,
        session_id: str,
        claim: Claim,
        ahead: bool,
        view: RigView | None,
        unsettled: bool = False,
    ) -> Outcome:
        """An end reported by ``rig_id`` for a followed session (unknown: ``NONE``, the
        caller decides); ``view`` is ``rig_id``'s newest status."""
        t = self.sessions.get(session_id)
        if t is None:
            return Outcome(Action.NONE, [claim])
        if t.rig_id != rig_id:
            signal = Signal.CLAIM_FOREIGN
        else:
            signal = classify_claim(session_id, claim.seq, ahead, view, unsettled)
        action = self._step(t, signal)
        if action is Action.HOLD:
            t.held.append(claim)
            return Outcome(action, [claim], t.phase)
        if action is Action.APPLY:
            claims, t.held = [*t.held, claim], []
            return Outcome(action, sorted(claims, key=lambda c: c.seq), t.phase)
        return Outcome(action, [claim], t.phase)

    def status(
        self, rig_id: str, view: RigView, unsettled: Callable[[str], bool] = lambda _: False
    ) -> list[tuple[str, Outcome]]:
        """A status of ``rig_id``: what it decides for each of the rig's followed sessions
        that has held claims or that the server ended (``(session, outcome)``);
        ``unsettled(session)``: a status that runs it came less than :data:`SETTLE_S` ago."""
        out: list[tuple[str, Outcome]] = []
        for sid, t in list(self.sessions.items()):
            if t.rig_id != rig_id or (t.phase is Phase.RUNNING and not t.held):
                continue
            if t.phase is Phase.CLAIMED:
                since: int | None = min(c.seq for c in t.held)
            else:
                since = t.end_seq if t.end_seq is not None else -RACE - 1
            action = self._step(t, classify_status(sid, view, since, unsettled(sid)))
            if action in (Action.APPLY, Action.REFUSE_CONTRADICTED):
                claims, t.held = sorted(t.held, key=lambda c: c.seq), []
                if claims:
                    out.append((sid, Outcome(action, claims, t.phase)))
            elif action is Action.STOP_RIG:
                claims, t.held = t.held, []  # what the running rig contradicts
                if claims:
                    out.append((sid, Outcome(Action.REFUSE_CONTRADICTED, claims, t.phase)))
                out.append((sid, Outcome(action, [], t.phase)))
        return out

    def claimed_rigs(self) -> set[str]:
        """Rigs with a session whose claim waits for their status."""
        return {t.rig_id for t in self.sessions.values() if t.phase is Phase.CLAIMED}

    def lost(self, session_id: str) -> Outcome:
        """The session's rig has been silent for longer than the grace."""
        t = self.sessions.get(session_id)
        if t is None:
            return Outcome(Action.NONE)
        action = self._step(t, Signal.LOST)
        t.held = []
        return Outcome(action, [], t.phase)

    def ended(self, session_id: str, end_seq: int | None) -> None:
        """The server closed the session (its end at ``end_seq``, when known)."""
        t = self.sessions.get(session_id)
        if t is None:
            return
        self._step(t, Signal.SERVER_ENDED)
        t.end_seq = end_seq if end_seq is not None and end_seq >= 0 else t.end_seq
