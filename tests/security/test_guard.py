"""The bridge's own checks of what a rig says (server.bridge.guard), as properties."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from server.bridge.guard import (
    DRIFT,
    RATE_MAX_HZ,
    SequenceClock,
    ahead_limit,
    frame_violation,
)

seqs = st.integers(min_value=0, max_value=2**40)
rates = st.floats(min_value=1000.0, max_value=RATE_MAX_HZ)
elapsed = st.floats(min_value=0.0, max_value=3600.0)


def test_a_status_period_and_a_frame_is_the_lead_allowed_at_once() -> None:
    assert ahead_limit(None) == ahead_limit(1000.0) == 250  # 0.2 s at 1 kHz + 50
    assert ahead_limit(4000.0) == 850
    assert ahead_limit(1e9) == ahead_limit(RATE_MAX_HZ)  # a rig cannot claim any rate
    assert ahead_limit(float("nan")) == 250


@given(seqs, rates, elapsed, st.floats(min_value=0.0, max_value=1.0))
def test_what_the_rig_can_have_made_since_its_newest_message_is_accepted(
    newest: int, rate: float, dt: float, share: float
) -> None:
    clock = SequenceClock(newest, 100.0, rate)
    lead = int(share * (ahead_limit(rate) + rate * dt))  # at most real time, no drift
    assert not clock.ahead(newest + lead, 100.0 + dt)
    assert frame_violation("rig-1", "rig-1", newest + lead, clock, 100.0 + dt) is None


@given(seqs, rates, elapsed, st.integers(min_value=1, max_value=2**40))
def test_more_than_that_is_refused(newest: int, rate: float, dt: float, extra: int) -> None:
    clock = SequenceClock(newest, 100.0, rate)
    beyond = newest + ahead_limit(rate) + int(rate * dt * DRIFT) + 1 + extra
    assert clock.ahead(beyond, 100.0 + dt)
    assert frame_violation("rig-1", "rig-1", beyond, clock, 100.0 + dt) == "seq-ahead"


@given(seqs, st.lists(st.integers(min_value=-(2**20), max_value=2**20), max_size=20))
def test_the_newest_only_moves_forward(start: int, steps: list[int]) -> None:
    clock = SequenceClock(start, 0.0)
    newest = start
    for i, step in enumerate(steps):
        clock.saw(max(0, newest + step), float(i))
        newest = max(newest, newest + step)
        assert clock.newest == newest


@given(seqs)
def test_a_frame_naming_another_rig_is_refused_and_nothing_known_is_no_reference(
    seq: int,
) -> None:
    assert frame_violation("rig-1", "rig-2", seq, None, 0.0) == "rig-mismatch"
    assert frame_violation("rig-1", "rig-1", seq, None, 0.0) is None
    assert not SequenceClock().ahead(seq, 0.0)  # a rig that showed nothing yet
