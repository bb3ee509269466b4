"""The rig is the authority on its own sessions (server.bridge.tracker): the state machine
as a table of transitions, and the tracker that runs it, message by message."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.bridge.tracker import (
    RACE,
    TRANSITIONS,
    Action,
    Claim,
    Phase,
    RigView,
    SessionTracker,
    Signal,
    classify_claim,
    classify_status,
    step,
)

P, S, A = Phase, Signal, Action

#: Every row: (phase, what reached the server, next phase, what the bridge does).
TABLE = [
    # A running session: a claim far ahead or contradicted is refused; one the rig's status
    # has not answered yet is held; one its status confirms is applied.
    (P.RUNNING, S.CLAIM_AHEAD, P.RUNNING, A.REFUSE_AHEAD),
    (P.RUNNING, S.CLAIM_CONTRADICTED, P.RUNNING, A.REFUSE_CONTRADICTED),
    (P.RUNNING, S.CLAIM_UNCONFIRMED, P.CLAIMED, A.HOLD),
    (P.RUNNING, S.CLAIM_CONFIRMED, P.RUNNING, A.APPLY),
    (P.RUNNING, S.STATUS_RUNS, P.RUNNING, A.NONE),
    (P.RUNNING, S.STATUS_RUNS_BEFORE, P.RUNNING, A.NONE),
    (P.RUNNING, S.STATUS_OTHER, P.RUNNING, A.NONE),  # the bridge's status rules end it
    (P.RUNNING, S.LOST, P.ENDED, A.ABORT_LOST),
    (P.RUNNING, S.SERVER_ENDED, P.ENDED, A.NONE),
    # A held claim: the next status decides, after the claim's own sample.
    (P.CLAIMED, S.STATUS_RUNS, P.RUNNING, A.REFUSE_CONTRADICTED),
    (P.CLAIMED, S.STATUS_RUNS_BEFORE, P.CLAIMED, A.NONE),
    (P.CLAIMED, S.STATUS_OTHER, P.RUNNING, A.APPLY),
    (P.CLAIMED, S.CLAIM_AHEAD, P.CLAIMED, A.REFUSE_AHEAD),
    (P.CLAIMED, S.CLAIM_CONTRADICTED, P.CLAIMED, A.REFUSE_CONTRADICTED),
    (P.CLAIMED, S.CLAIM_UNCONFIRMED, P.CLAIMED, A.HOLD),
    (P.CLAIMED, S.CLAIM_CONFIRMED, P.RUNNING, A.APPLY),
    (P.CLAIMED, S.LOST, P.ENDED, A.ABORT_LOST),
    (P.CLAIMED, S.SERVER_ENDED, P.ENDED, A.NONE),
    # Ended on the server: a status that still runs it after the end is a dispute.
    (P.ENDED, S.STATUS_RUNS, P.DISPUTED, A.STOP_RIG),
    (P.ENDED, S.STATUS_RUNS_BEFORE, P.ENDED, A.NONE),
    (P.ENDED, S.STATUS_OTHER, P.ENDED, A.APPLY),
    (P.ENDED, S.CLAIM_AHEAD, P.ENDED, A.REFUSE_AHEAD),
    (P.ENDED, S.CLAIM_CONTRADICTED, P.ENDED, A.REFUSE_CONTRADICTED),
    (P.ENDED, S.CLAIM_UNCONFIRMED, P.ENDED, A.HOLD),
    (P.ENDED, S.CLAIM_CONFIRMED, P.ENDED, A.APPLY),
    (P.ENDED, S.LOST, P.ENDED, A.NONE),
    (P.ENDED, S.SERVER_ENDED, P.ENDED, A.NONE),
    (P.DISPUTED, S.STATUS_RUNS, P.DISPUTED, A.STOP_RIG),
    (P.DISPUTED, S.STATUS_RUNS_BEFORE, P.DISPUTED, A.NONE),
    (P.DISPUTED, S.STATUS_OTHER, P.ENDED, A.APPLY),
    (P.DISPUTED, S.CLAIM_AHEAD, P.DISPUTED, A.REFUSE_AHEAD),
    (P.DISPUTED, S.CLAIM_CONTRADICTED, P.DISPUTED, A.REFUSE_CONTRADICTED),
    (P.DISPUTED, S.CLAIM_UNCONFIRMED, P.DISPUTED, A.HOLD),
    (P.DISPUTED, S.CLAIM_CONFIRMED, P.DISPUTED, A.APPLY),
    (P.DISPUTED, S.LOST, P.ENDED, A.NONE),
    (P.DISPUTED, S.SERVER_ENDED, P.DISPUTED, A.NONE),
    # Whatever the phase, a rig's claim about another rig's session is refused at once.
    *[(phase, S.CLAIM_FOREIGN, phase, A.REFUSE_FOREIGN) for phase in P],
]


@pytest.mark.parametrize(("phase", "signal", "after", "action"), TABLE)
def test_each_transition(phase: Phase, signal: Signal, after: Phase, action: Action) -> None:
    assert step(phase, signal) == (after, action)


def test_the_table_covers_every_phase_and_signal_and_the_machine_nothing_else() -> None:
    pairs = {(p, s) for p, s, _, _ in TABLE}
    assert pairs == {(p, s) for p in Phase for s in Signal}
    assert set(TRANSITIONS) <= pairs


def test_no_transition_closes_stops_or_fails_a_session_the_rig_runs() -> None:
    """What the rig's status says it runs is never ended by a claim: a claim ahead, one
    its status contradicts or one it has not answered yet changes nothing but a hold."""
    for phase in (P.RUNNING, P.CLAIMED):
        for signal in (S.CLAIM_FOREIGN, S.CLAIM_AHEAD, S.CLAIM_CONTRADICTED,
                       S.CLAIM_UNCONFIRMED, S.STATUS_RUNS, S.STATUS_RUNS_BEFORE):  # fmt: skip
            after, action = step(phase, signal)
            assert after in (P.RUNNING, P.CLAIMED) and action is not A.APPLY


seqs = st.integers(min_value=0, max_value=2**40)


@given(seqs, st.integers(min_value=-(10**6), max_value=10**6))
def test_claims_are_judged_by_the_rigs_own_status(claim: int, lead: int) -> None:
    status = max(0, claim + lead)
    runs = RigView("s1", "running", status)
    signal = classify_claim("s1", claim, False, runs)
    assert signal is (S.CLAIM_CONTRADICTED if status > claim + RACE else S.CLAIM_UNCONFIRMED)
    assert classify_claim("s1", claim, True, runs) is S.CLAIM_AHEAD
    assert classify_claim("s1", claim, False, None) is S.CLAIM_UNCONFIRMED
    for other in (RigView("s2", "running", status), RigView("s1", "stopped", status)):
        assert classify_claim("s1", claim, False, other) is S.CLAIM_CONFIRMED
    since = classify_status("s1", runs, claim)
    assert since is (S.STATUS_RUNS if status > claim + RACE else S.STATUS_RUNS_BEFORE)
    assert classify_status("s1", runs, None) is S.STATUS_RUNS_BEFORE


def test_a_forged_end_is_held_then_refused_by_the_next_status() -> None:
    t = SessionTracker()
    t.follow("s1", "rig-1")
    forged = Claim(1000, ("event", "forged end"))
    out = t.claim("rig-1", "s1", forged, False, RigView("s1", "running", 990))
    assert out.action is A.HOLD and t.phase("s1") is P.CLAIMED
    assert t.status("rig-1", RigView("s1", "running", 1020)) == []  # built before it
    [(sid, out)] = t.status("rig-1", RigView("s1", "running", 1200))
    assert (sid, out.action, out.claims) == ("s1", A.REFUSE_CONTRADICTED, [forged])
    assert t.phase("s1") is P.RUNNING


def test_a_real_stop_is_held_then_applied_with_the_status_that_shows_it() -> None:
    t = SessionTracker()
    t.follow("s1", "rig-1")
    first, second = Claim(1000, ("samples", 1000)), Claim(1001, ("event", "safety stop"))
    assert t.claim("rig-1", "s1", second, False, RigView("s1", "running", 990)).action is A.HOLD
    assert t.claim("rig-1", "s1", first, False, RigView("s1", "running", 990)).action is A.HOLD
    assert t.status("rig-2", RigView("s1", "stopped", 1100)) == []  # another rig's status
    [(_, out)] = t.status("rig-1", RigView("s1", "stopped", 1100))
    assert out.action is A.APPLY and out.claims == [first, second]  # in sample order


def test_a_session_the_server_ended_that_the_rig_still_runs_is_disputed() -> None:
    t = SessionTracker()
    t.follow("s1", "rig-1")
    t.ended("s1", 5000)
    assert t.status("rig-1", RigView("s1", "running", 5040)) == []  # built before the end
    [(_, out)] = t.status("rig-1", RigView("s1", "running", 5100))
    assert out.action is A.STOP_RIG and t.phase("s1") is P.DISPUTED
    [(_, out)] = t.status("rig-1", RigView("s1", "running", 5300))
    assert out.action is A.STOP_RIG  # asked again while it runs (the bridge rate-limits)
    assert t.status("rig-1", RigView("", "idle", 5400)) == []
    assert t.phase("s1") is P.ENDED
    t.follow("s1", "rig-1")  # resumed (the rig was back and still ran it)
    assert t.phase("s1") is P.RUNNING


def test_a_silent_rig_ends_its_session_and_unknown_sessions_are_the_callers() -> None:
    t = SessionTracker()
    t.follow("s1", "rig-1")
    assert t.lost("s1").action is A.ABORT_LOST and t.phase("s1") is P.ENDED
    assert t.claim("rig-1", "nope", Claim(1), False, None).action is A.NONE
    assert t.lost("nope").action is A.NONE


def test_not_running_is_believed_only_once_the_statuses_that_run_it_have_settled() -> None:
    """A forged status saying the rig no longer runs the session, among the rig's own that
    run it five times a second, confirms nothing."""
    t = SessionTracker()
    t.follow("s1", "rig-1")
    claim = Claim(1000, ("event", "forged end"))
    stopped = RigView("", "idle", 1100)
    assert t.claim("rig-1", "s1", claim, False, stopped, unsettled=True).action is A.HOLD
    assert t.status("rig-1", stopped, lambda _: True) == []  # still unsettled: held
    assert t.claimed_rigs() == {"rig-1"}
    [(_, out)] = t.status("rig-1", RigView("s1", "running", 1200), lambda _: True)
    assert out.action is A.REFUSE_CONTRADICTED and t.claimed_rigs() == set()
    # A real end: the statuses that run it stop coming; once settled, it is applied.
    assert t.claim("rig-1", "s1", Claim(1300), False, stopped, unsettled=True).action is A.HOLD
    [(_, out)] = t.status("rig-1", stopped, lambda _: False)
    assert out.action is A.APPLY
    assert classify_claim("s1", 1, False, stopped, unsettled=True) is S.CLAIM_UNCONFIRMED
    assert classify_status("s1", stopped, 1, unsettled=True) is S.STATUS_RUNS_BEFORE


@given(st.sampled_from(list(P)), seqs, st.booleans(), st.booleans())
def test_a_rig_cannot_end_another_rigs_session(
    phase: Phase, seq: int, ahead: bool, unsettled: bool
) -> None:
    """The failure CI found: rig-B (a stolen certificate) reports rig-A's session ended
    on its own key. Judged against rig-B's status, which does not run rig-A's session, the
    end read as confirmed whenever rig-A's last status was more than SETTLE_S old (a loaded
    server). A claim is judged only for the rig that runs the session; another's is refused,
    in every phase, and leaves the phase and the held claims as they were."""
    t = SessionTracker()
    t.follow("s1", "rig-A")
    held = Claim(seq, ("samples", seq))
    if phase is P.CLAIMED:
        t.claim("rig-A", "s1", held, False, RigView("s1", "running", seq))
    elif phase is not P.RUNNING:
        t.ended("s1", seq)
        if phase is P.DISPUTED:
            t.status("rig-A", RigView("s1", "running", seq + RACE + 1))
    assert t.phase("s1") is phase
    forged = Claim(seq, ("event", "forged end"))
    rig_b = RigView("", "idle", seq)  # rig-B's own status: it runs nothing
    out = t.claim("rig-B", "s1", forged, ahead, rig_b, unsettled)
    assert out.action is A.REFUSE_FOREIGN and out.claims == [forged]
    assert t.phase("s1") is phase
    assert t.sessions["s1"].held == ([held] if phase is P.CLAIMED else [])
    # The same claim from the rig that runs the session, its status agreeing, is applied.
    rig_a = RigView("", "idle", seq)
    if not ahead and phase is not P.CLAIMED:
        assert t.claim("rig-A", "s1", forged, False, rig_a).action is A.APPLY
