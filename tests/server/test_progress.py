"""Tests of server.sessions.progress: the assist-as-needed rule for a_h and the series."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.sessions.progress import progress_series, recommend_a_h


def session(
    hdr: float = 0.9,
    stops: int = 0,
    rms: float | None = 0.010,
    *,
    state: str = "completed",
    ident: str | None = None,
    a_h: float | None = None,
    sparc: float | None = -1.6,
    work: float = 12.0,
) -> dict[str, Any]:
    """A history entry shaped like session_metrics output plus state, id and a_h."""
    entry: dict[str, Any] = {
        "time_fraction": {"H-DR": hdr, "R-DR": 1.0 - hdr, "TS-SR": 0.0, "SS-SR": 0.0},
        "rms_error_m": rms,
        "safety_stops": stops,
        "smoothness_sparc": sparc,
        "work_patient_J": work,
        "state": state,
    }
    if ident is not None:
        entry["id"] = ident
    if a_h is not None:
        entry["a_h"] = a_h
    return entry


# --------------------------------------------------------------------------- widen


def test_widen_after_three_good_sessions() -> None:
    history = [
        session(0.2, 3, ident="s0"),  # long ago, outside the window
        session(0.82, rms=0.014, ident="s1"),
        session(0.85, rms=0.015, ident="s2"),
        session(0.91, rms=0.016, ident="s3"),  # 0.016 = 0.8 · 0.020, exactly on the limit
    ]
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "widen"
    assert rec["recommended_a_h"] == pytest.approx(0.025)
    assert rec["based_on"] == ["s1", "s2", "s3"]
    for text in ("2.0 cm", "2.5 cm", "82%", "85%", "91%", "1.6 cm"):
        assert text in rec["reason"]


def test_widen_uses_each_sessions_own_a_h_for_the_error_limit() -> None:
    # errors of 11 mm pass 0.8 · 15 mm = 12 mm, not 0.8 · 10 mm = 8 mm
    history = [session(0.9, rms=0.011, a_h=0.015) for _ in range(3)]
    assert recommend_a_h(history, 0.010)["change"] == "widen"
    history = [session(0.9, rms=0.011) for _ in range(3)]
    assert recommend_a_h(history, 0.010)["change"] == "keep"


@pytest.mark.parametrize(
    "spoiler",
    [
        session(0.79),  # just short of 80 % in H-DR
        session(0.9, rms=0.0161),  # error above 0.8 · a_h
        session(0.9, rms=None),  # no error known
        session(0.6),  # neither widen nor narrow
    ],
)
def test_keep_when_one_of_the_last_three_falls_short(spoiler: dict[str, Any]) -> None:
    history = [spoiler, session(0.9), session(0.95)]
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "keep"
    assert rec["recommended_a_h"] == 0.020
    assert rec["based_on"] == [0, 1, 2]
    assert "Keep a_h at 2.0 cm" in rec["reason"]


def test_an_error_just_over_its_limit_says_over_though_both_read_the_same_to_a_tenth() -> None:
    history = [session(0.9, rms=0.0161), session(0.9), session(0.95)]  # limit 1.6 cm
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "keep"
    assert "RMS error 1.6 cm (over the 1.6 cm limit), 1.0 cm (within" in rec["reason"]


def test_a_stop_three_sessions_ago_blocks_widening_but_does_not_narrow() -> None:
    history = [session(0.9, stops=1), session(0.9), session(0.9)]
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "keep"
    assert "safety stops 1, 0, 0" in rec["reason"]


# --------------------------------------------------------------------------- narrow


def test_narrow_after_a_safety_stop_in_the_last_two() -> None:
    history = [session(0.9), session(0.9), session(0.9, stops=2, ident="x"), session(0.9)]
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "narrow"
    assert rec["recommended_a_h"] == pytest.approx(0.015)
    assert rec["based_on"] == ["x", 3]
    assert "session 3 had 2 safety stops" in rec["reason"]


def test_narrow_when_little_time_in_the_free_band() -> None:
    history = [session(0.9), session(0.9), session(0.9), session(0.49)]
    rec = recommend_a_h(history, 0.020, step=0.002)
    assert rec["change"] == "narrow"
    assert rec["recommended_a_h"] == pytest.approx(0.018)
    assert "49%" in rec["reason"] and "below 50%" in rec["reason"]
    # exactly 50 % is not below
    history[-1] = session(0.5)
    assert recommend_a_h(history, 0.020)["change"] == "keep"


def test_stopped_sessions_count_and_unfinished_ones_do_not() -> None:
    good = [session(0.9), session(0.9), session(0.9)]
    stopped = session(0.9, stops=1, state="stopped")
    assert recommend_a_h([*good, stopped], 0.02)["change"] == "narrow"
    for state in ("aborted", "running", "created"):
        assert recommend_a_h([*good, session(0.1, 5, state=state)], 0.02)["change"] == "widen"


# --------------------------------------------------------------------------- limits


def test_clipped_at_the_upper_limit() -> None:
    history = [session(0.95) for _ in range(3)]
    rec = recommend_a_h(history, 0.298, hi=0.3)
    assert rec["change"] == "widen"
    assert rec["recommended_a_h"] == pytest.approx(0.3)
    assert "upper limit" in rec["reason"]
    at_limit = recommend_a_h(history, 0.3, hi=0.3)
    assert at_limit["change"] == "keep"
    assert at_limit["recommended_a_h"] == 0.3
    assert "rule says widen" in at_limit["reason"]


def test_clipped_at_the_lower_limit() -> None:
    history = [session(0.9), session(0.9), session(0.3)]
    rec = recommend_a_h(history, 0.003)
    assert rec["change"] == "narrow"
    assert rec["recommended_a_h"] == 0.0
    at_limit = recommend_a_h(history, 0.0)
    assert at_limit["change"] == "keep"
    assert at_limit["recommended_a_h"] == 0.0
    assert "lower limit" in at_limit["reason"]


def test_a_current_value_outside_the_limits_is_brought_inside() -> None:
    history = [session(0.7) for _ in range(3)]  # keep
    rec = recommend_a_h(history, 0.35, lo=0.0, hi=0.3)
    assert rec["change"] == "narrow"
    assert rec["recommended_a_h"] == 0.3


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="lo"):
        recommend_a_h([], 0.01, lo=0.2, hi=0.1)
    with pytest.raises(ValueError, match="step"):
        recommend_a_h([], 0.01, step=-0.001)
    with pytest.raises(ValueError, match="current_a_h"):
        recommend_a_h([], float("nan"))


# --------------------------------------------------------------------------- too few


@pytest.mark.parametrize("count", [0, 1, 2])
def test_not_enough_sessions(count: int) -> None:
    history = [session(0.1, stops=4) for _ in range(count)]  # would narrow with a third
    history.append(session(0.1, 4, state="aborted"))  # does not count
    rec = recommend_a_h(history, 0.02)
    assert rec["change"] == "keep"
    assert rec["recommended_a_h"] == 0.02
    assert "not enough sessions" in rec["reason"]
    assert rec["based_on"] == list(range(count))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.builds(
            session,
            st.floats(0.0, 1.0),
            st.integers(0, 3),
            st.one_of(st.none(), st.floats(0.0, 0.05)),
            state=st.sampled_from(["completed", "stopped", "aborted"]),
        ),
        max_size=8,
    ),
    st.floats(0.0, 0.3),
    st.floats(0.0, 0.05),
)
def test_property_result_within_limits_and_one_step(
    history: list[dict[str, Any]], current: float, step: float
) -> None:
    rec = recommend_a_h(history, current, step=step, lo=0.0, hi=0.3)
    assert 0.0 <= rec["recommended_a_h"] <= 0.3
    assert abs(rec["recommended_a_h"] - current) <= step + 1e-12
    delta = rec["recommended_a_h"] - current
    if abs(delta) > 1e-9:
        assert rec["change"] == ("widen" if delta > 0 else "narrow")
    elif abs(delta) < 1e-13:
        assert rec["change"] == "keep"
    assert isinstance(rec["reason"], str) and rec["reason"]


# --------------------------------------------------------------------------- series


def test_progress_series() -> None:
    history = [
        session(0.5, 1, 0.02, ident="a", a_h=0.01, sparc=-2.0, work=10.0),
        {"time_fraction": {"H-DR": 0.75}, "state": "stopped"},  # a sparse entry
        {**session(0.9, 0, 0.01, ident="c", sparc=None, work=14.5), "duration_s": 120.0},
    ]
    series = progress_series(history)
    assert series == {
        "session": ["a", 1, "c"],
        "time_fraction_hdr": [0.5, 0.75, 0.9],
        "rms_error_m": [0.02, None, 0.01],
        "safety_stops": [1, None, 0],
        "smoothness_sparc": [-2.0, None, None],
        "work_patient_J": [10.0, None, 14.5],
        "work_patient_J_per_min": [None, None, 7.25],
        "a_h": [0.01, None, None],
    }
    assert "a_h" not in progress_series([session()])
    assert progress_series([]) == {
        "session": [],
        "time_fraction_hdr": [],
        "rms_error_m": [],
        "safety_stops": [],
        "smoothness_sparc": [],
        "work_patient_J": [],
        "work_patient_J_per_min": [],
    }


def test_nested_session_records() -> None:
    """A session record with the metrics under "metrics" and a_h under "params"."""
    metrics = session(0.9)
    del metrics["state"]
    record = {"id": "r", "state": "completed", "params": {"a_h": 0.04}, "metrics": metrics}
    series = progress_series([record])
    assert series["a_h"] == [0.04] and series["time_fraction_hdr"] == [0.9]
    assert recommend_a_h([record] * 3, 0.04)["change"] == "widen"


def test_a_session_of_a_few_seconds_does_not_count() -> None:
    """A session stopped after seconds says nothing of the band (an audit saw a narrowing
    from an 8.6 s session); from MIN_SESSION_S on it counts."""
    from server.sessions.progress import MIN_SESSION_S

    good = [{**session(0.9), "duration_s": 300.0} for _ in range(3)]
    brief = {**session(0.1, ident="brief"), "duration_s": 8.6}
    rec = recommend_a_h([*good, brief], 0.02)
    assert rec["change"] == "widen" and "brief" not in rec["based_on"], rec
    long_enough = {**brief, "duration_s": MIN_SESSION_S}
    assert recommend_a_h([*good, long_enough], 0.02)["change"] == "narrow"


def test_no_time_in_an_empty_free_band_is_not_a_reason_to_narrow() -> None:
    """With a_h = 0 the hand is never in H-DR by construction: such a session narrows only
    by its safety stops."""
    good = [session(0.9, a_h=0.02), session(0.9, a_h=0.02)]
    empty = session(0.0, a_h=0.0, ident="zero")
    assert recommend_a_h([*good, empty], 0.02)["change"] == "keep"
    stopped = session(0.0, stops=1, a_h=0.0, state="stopped", ident="zero")
    rec = recommend_a_h([*good, stopped], 0.02)
    assert rec["change"] == "narrow" and "safety stop" in rec["reason"], rec


# --------------------------------------------------------------------------- the reason's words


def test_the_reason_names_sessions_by_number_and_day_never_by_id() -> None:
    """A therapist reads the reason: sessions by their number (the progress chart's) and
    day, lengths in cm to 0.1 cm, no float noise (an audit saw "0.024999999 m" and UUIDs)."""
    ids = [f"3f2a0b1c-0000-4000-8000-00000000000{i}" for i in range(4)]
    history = [
        {**session(0.9, rms=0.0149999, ident=ident, a_h=0.024999999),
         "started_at": f"2026-12-1{i}T09:30:00+00:00"}
        for i, ident in enumerate(ids)
    ]  # fmt: skip
    rec = recommend_a_h(history, 0.024999999)
    assert rec["change"] == "widen" and rec["based_on"] == ids[1:]
    assert rec["recommended_a_h"] == pytest.approx(0.029999999)  # the machine value as it was
    assert rec["reason"].startswith("Widen a_h from 2.5 cm to 3.0 cm: ")
    assert "sessions 2 (11 Dec), 3 (12 Dec), 4 (13 Dec)" in rec["reason"]
    assert "RMS error 1.5 cm (within the 2.0 cm limit)" in rec["reason"]
    history[-1]["safety_stops"] = 1
    rec = recommend_a_h(history, 0.024999999)
    narrow = "Narrow a_h from 2.5 cm to 2.0 cm: session 4 (13 Dec) had 1 safety stop."
    assert rec["reason"] == narrow
    for ident in ids:
        assert ident not in rec["reason"]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.builds(
            session,
            st.floats(0.0, 1.0),
            st.integers(0, 3),
            st.one_of(st.none(), st.floats(0.0, 0.05)),
            state=st.sampled_from(["completed", "stopped"]),
            ident=st.uuids().map(str),
            a_h=st.one_of(st.none(), st.floats(0.0, 0.3)),
        ),
        max_size=6,
    ),
    st.floats(0.0, 0.3),
    st.floats(0.0, 0.05),
)
def test_property_the_reason_has_no_id_no_metres_and_lengths_to_a_tenth_of_a_cm(
    history: list[dict[str, Any]], current: float, step: float
) -> None:
    import re

    reason = recommend_a_h(history, current, step=step)["reason"]
    assert not any(entry["id"] in reason for entry in history), reason
    assert not re.search(r"\d m\b|mm\b|\d\.\d{2,}", reason), reason
    assert all(re.fullmatch(r"-?\d+\.\d", x) for x in re.findall(r"(\S+) cm\b", reason)), reason


def test_a_session_is_named_by_its_day_in_the_clinics_time_zone() -> None:
    """A session at 09:30 in Sydney is stored as 22:30 UTC of the day before: the reason
    names it by the clinic's day (the day the therapist saw the patient)."""
    from zoneinfo import ZoneInfo

    history = [
        {**session(0.9, ident=f"s{i}"), "started_at": f"2026-12-1{i}T22:30:00+00:00"}
        for i in range(3)
    ]
    utc = recommend_a_h(history, 0.02)["reason"]
    sydney = recommend_a_h(history, 0.02, zone=ZoneInfo("Australia/Sydney"))["reason"]
    assert "sessions 1 (10 Dec), 2 (11 Dec), 3 (12 Dec)" in utc
    assert "sessions 1 (11 Dec), 2 (12 Dec), 3 (13 Dec)" in sydney


# --------------------------------------------------------------------------- worked sentences
# What the therapist reads, word for word, in each branch of the rule (mutation testing found
# the reasons' words and the windows' edges untested: a reason set to None, a window taken
# from the wrong end, a default limit changed all survived).

THREE_GOOD = [session(), session(), session()]
NUMBERS_GOOD = (
    "sessions 1, 2, 3 had 90%, 90%, 90% of the time in H-DR; safety stops 0, 0, 0; RMS error "
    "1.0 cm (within the {lim} limit), 1.0 cm (within the {lim} limit), 1.0 cm (within the "
    "{lim} limit) (the typical distance from the path)"
)
WANTED = (
    "at least 80% of the time in H-DR (the free band), no safety stop and an RMS error within "
    "0.8 × a_h"
)


def test_widen_in_words_with_80_percent_exactly() -> None:
    history = [session(0.82, rms=0.014), session(0.80, rms=0.015), session(0.91, rms=0.016)]
    rec = recommend_a_h(history, 0.020)
    assert rec["reason"] == (
        f"Widen a_h from 2.0 cm to 2.5 cm: each of the last 3 sessions had {WANTED}: sessions "
        "1, 2, 3 had 82%, 80%, 91% of the time in H-DR; safety stops 0, 0, 0; RMS error 1.4 cm "
        "(within the 1.6 cm limit), 1.5 cm (within the 1.6 cm limit), 1.6 cm (within the 1.6 "
        "cm limit) (the typical distance from the path)."
    )


def test_narrow_in_words_every_cause_of_the_last_two() -> None:
    history = [session(), session(), session(0.4, 1), session(0.45, 2)]
    rec = recommend_a_h(history, 0.030)
    assert (rec["change"], rec["based_on"]) == ("narrow", [2, 3])
    assert rec["reason"] == (
        "Narrow a_h from 3.0 cm to 2.5 cm: session 3 had 1 safety stop; session 3 spent 40% of "
        "the time in H-DR (below 50%); session 4 had 2 safety stops; session 4 spent 45% of "
        "the time in H-DR (below 50%)."
    )


def test_the_narrowing_window_is_the_last_two_of_five() -> None:
    """A stop in session 3 of 5 is outside the last two: it blocks widening (the last
    three) but does not narrow."""
    history = [session(), session(), session(0.9, 1), session(), session()]
    rec = recommend_a_h(history, 0.020)
    assert (rec["change"], rec["based_on"]) == ("keep", [2, 3, 4])
    assert rec["reason"] == (
        f"Keep a_h at 2.0 cm: widening needs, in each of the last 3 sessions, {WANTED}; "
        "narrowing needs a safety stop, or under 50% of the time in H-DR, in one of the last 2. "
        "Neither holds: sessions 3, 4, 5 had 90%, 90%, 90% of the time in H-DR; safety stops 1, "
        "0, 0; RMS error 1.0 cm (within the 1.6 cm limit), 1.0 cm (within the 1.6 cm limit), "
        "1.0 cm (within the 1.6 cm limit) (the typical distance from the path)."
    )


def test_the_default_upper_limit_is_30_cm_in_words() -> None:
    rec = recommend_a_h(THREE_GOOD, 0.298)
    assert rec["recommended_a_h"] == pytest.approx(0.30)
    assert rec["reason"] == (
        "Widen a_h from 29.8 cm to 30.0 cm (the upper limit; 30.3 cm was due): each of the "
        f"last 3 sessions had {WANTED}: {NUMBERS_GOOD.format(lim='23.8 cm')}."
    )
    at = recommend_a_h(THREE_GOOD, 0.30)
    assert (at["change"], at["recommended_a_h"]) == ("keep", pytest.approx(0.30))
    assert at["reason"] == (
        "Keep a_h at 30.0 cm, the upper limit, although the rule says widen: each of the last "
        f"3 sessions had {WANTED}: {NUMBERS_GOOD.format(lim='24.0 cm')}."
    )


def test_a_value_outside_the_limits_in_words_and_a_single_allowed_value() -> None:
    rec = recommend_a_h(THREE_GOOD, 0.35)
    assert (rec["change"], rec["recommended_a_h"]) == ("narrow", pytest.approx(0.30))
    assert rec["reason"] == (
        "Set a_h from 35.0 cm to the upper limit 30.0 cm, outside which it was; the rule says "
        f"widen: each of the last 3 sessions had {WANTED}: {NUMBERS_GOOD.format(lim='28.0 cm')}."
    )
    one = recommend_a_h(THREE_GOOD, 0.05, lo=0.05, hi=0.05)  # lo = hi is allowed
    assert (one["change"], one["recommended_a_h"]) == ("keep", pytest.approx(0.05))


def test_not_enough_sessions_in_words() -> None:
    rec = recommend_a_h([session()], 0.02)
    assert rec["reason"] == (
        "Keep a_h at 2.0 cm: not enough sessions of at least a minute yet (1 of the 3 needed; "
        "shorter or unfinished ones are not counted)."
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"current_a_h": float("nan")}, "current_a_h = nan must be finite"),
        ({"hi": float("nan")}, "hi = nan must be finite"),
        ({"lo": float("inf")}, "lo = inf must be finite"),
        ({"step": float("nan")}, "step = nan must be finite"),
        ({"step": -1.0}, "step = -1.0 must be ≥ 0"),
        ({"lo": 0.2, "hi": 0.1}, "lo = 0.2 must not exceed hi = 0.1"),
    ],
)
def test_a_bad_argument_is_named_in_words(kwargs: dict[str, float], message: str) -> None:
    args: dict[str, Any] = {"current_a_h": 0.02} | kwargs
    with pytest.raises(ValueError) as caught:
        recommend_a_h([], **args)
    assert str(caught.value) == message


def test_missing_or_non_finite_figures_read_n_a_and_block_widening() -> None:
    """A NaN RMS error (a sensor fault) or a missing H-DR share is unknown, not a number:
    "n/a" in the reason, and no widening on it."""
    history = [session(), session(rms=float("nan")), session()]
    history[2]["time_fraction"] = {"R-DR": 1.0}
    rec = recommend_a_h(history, 0.020)
    assert rec["change"] == "keep"
    assert "had 90%, 90%, n/a of the time in H-DR" in rec["reason"]
    assert "1.0 cm (within the 1.6 cm limit), n/a (limit 1.6 cm), 1.0 cm" in rec["reason"]
    series = progress_series(history)
    assert series["rms_error_m"] == [0.010, None, 0.010]
    assert series["time_fraction_hdr"] == [0.9, 0.9, None]


def test_lengths_are_rounded_to_a_tenth_of_a_cm_not_up() -> None:
    rec = recommend_a_h([session()], 0.02449)
    assert rec["reason"].startswith("Keep a_h at 2.4 cm:")


def test_an_entrys_own_a_h_wins_over_its_params_and_a_bad_start_time_names_no_day() -> None:
    entry = session(ident="own", a_h=0.03) | {"params": {"a_h": 0.05}}
    assert progress_series([entry])["a_h"] == [0.03]
    odd = session(0.3) | {"started_at": "not a time"}
    rec = recommend_a_h([session(), odd], 0.02)
    assert rec["change"] == "keep" and "session 2 spent" not in rec["reason"]  # 2 of 3 needed
    rec = recommend_a_h([session(), session(), odd], 0.02)
    assert "session 3 spent 30% of the time in H-DR" in rec["reason"]


def test_work_per_minute_of_a_session_under_a_second() -> None:
    entry = session(work=1.0) | {"duration_s": 0.5}
    assert progress_series([entry])["work_patient_J_per_min"] == [pytest.approx(120.0)]
    assert progress_series([session() | {"duration_s": 0.0}])["work_patient_J_per_min"] == [None]
