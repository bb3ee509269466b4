"""Assist-as-needed progression of the free band ``a_h`` from past sessions' metrics.

Pure functions over the dicts :func:`controller.analysis.metrics.session_metrics` returns,
one per session, oldest first. An entry may be the metrics themselves with extra keys, or
a session record with the metrics under ``"metrics"``; extra keys read here are ``state``
(the session's :class:`~server.sessions.models.SessionState` value), ``id``, ``a_h``
(m, the free-band radius the session ran with; also read from ``params["a_h"]``) and
``started_at`` (ISO 8601, for the day the reason names a session by).

The rule (:func:`recommend_a_h`)
--------------------------------
*Finished* sessions are those whose ``state`` is ``"completed"`` or ``"stopped"`` (a
session a safety stop ended is ``stopped``, and it must weigh on the decision), or that
carry no ``state`` at all, that have a ``time_fraction`` and that lasted at least
:data:`MIN_SESSION_S` (their ``duration_s``, when recorded; a session stopped after a few
seconds says nothing of the band); any other entry (created, running, aborted, too short) is
skipped. A session run with ``a_h = 0`` (no free band: ``H`` is 0 by construction) narrows
only by its safety stops. With ``H`` the fraction of time in H-DR
(``time_fraction["H-DR"]``), ``S`` the number of safety stops (``safety_stops``) and ``E``
the RMS error ``rms_error_m`` (m):

1. fewer than 3 finished sessions → **keep** ("not enough sessions");
2. **narrow** by ``step`` when either of the last 2 finished sessions had ``S ≥ 1`` or
   ``H < 0.5`` (checked first: safety before progress);
3. **widen** by ``step`` when each of the last 3 finished sessions had ``H ≥ 0.8``,
   ``S = 0`` and ``E ≤ 0.8 · a_h``, with ``a_h`` the session's own value when it is
   recorded and ``current_a_h`` otherwise (the typical error stays well inside the free
   band); a missing value never counts as met;
4. otherwise **keep**.

The recommendation is clipped to ``[lo, hi]``; ``change`` compares the clipped value with
``current_a_h`` (so a widening that the upper limit cancels reads ``"keep"``, and the reason
says so). With ``a_h = 0`` the free band is empty, ``H`` is 0 and the rule never widens:
leaving the robot-dominant stage is the therapist's decision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime, tzinfo
from typing import Any, Literal

__all__ = [
    "FINISHED_STATES",
    "HDR_NARROW_BELOW",
    "HDR_WIDEN_AT",
    "MIN_SESSION_S",
    "RMS_WIDEN_FACTOR",
    "counts",
    "progress_series",
    "recommend_a_h",
]

#: Session states whose metrics count.
FINISHED_STATES = frozenset({"completed", "stopped"})
#: Sessions shorter than this (s) do not count. A minute's exercise recorded at 1 kHz spans
#: 59.999 s from its first sample to its last: the comparison allows a second for that.
MIN_SESSION_S = 60.0
_LENGTH_TOLERANCE_S = 1.0
#: Widen needs at least this fraction of time in H-DR in each of the last 3 sessions.
HDR_WIDEN_AT = 0.8
#: Narrow when either of the last 2 sessions spent less than this fraction in H-DR.
HDR_NARROW_BELOW = 0.5
#: Widen needs ``rms_error_m ≤ RMS_WIDEN_FACTOR · a_h``.
RMS_WIDEN_FACTOR = 0.8
_WIDEN_WINDOW = 3
_NARROW_WINDOW = 2
_EPS = 1e-12

Change = Literal["widen", "narrow", "keep"]


def _flat(entry: Mapping[str, Any]) -> dict[str, Any]:
    """The metrics of an entry with its own keys on top (``metrics`` may be nested)."""
    nested = entry.get("metrics")
    out: dict[str, Any] = dict(nested) if isinstance(nested, Mapping) else {}
    out.update({k: v for k, v in entry.items() if k != "metrics"})
    if out.get("a_h") is None:
        params = entry.get("params")
        if isinstance(params, Mapping) and params.get("a_h") is not None:
            out["a_h"] = params["a_h"]
    return out


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


def _hdr(entry: Mapping[str, Any]) -> float | None:
    fractions = entry.get("time_fraction")
    return _number(fractions.get("H-DR")) if isinstance(fractions, Mapping) else None


def _label(entry: Mapping[str, Any], index: int) -> Any:
    """The session's ``id`` when it has one, else its index in ``history``."""
    ident = entry.get("id")
    return ident if ident is not None else index


_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def _name(entry: Mapping[str, Any], index: int, zone: tzinfo) -> str:
    """The session as a therapist reads it: its number in ``history`` (1 = oldest, the
    progress chart's "session number") and its day in the clinic's ``zone`` (``started_at``,
    e.g. ``"14 Dec"``; a time without a zone is taken as UTC)."""
    started = entry.get("started_at")
    try:
        day = datetime.fromisoformat(str(started)) if started else None
    except ValueError:
        day = None
    if day is not None:
        day = (day if day.tzinfo else day.replace(tzinfo=UTC)).astimezone(zone)
    when = f" ({day.day} {_MONTHS[day.month - 1]})" if day is not None else ""
    return f"{index + 1}{when}"


def counts(entry: Mapping[str, Any]) -> bool:
    """Whether a session (its record, or its metrics with extra keys: the module docstring)
    is a *finished* session that the rule weighs: the one test of what counts, for the
    recommendation and for the trend of the patients list alike."""
    return _finished(_flat(entry))


def _finished(entry: Mapping[str, Any]) -> bool:
    state = entry.get("state")
    duration = _number(entry.get("duration_s"))
    return (
        (state is None or str(state) in FINISHED_STATES)
        and isinstance(entry.get("time_fraction"), Mapping)
        and (duration is None or duration >= MIN_SESSION_S - _LENGTH_TOLERANCE_S)
    )


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{100.0 * value:.0f}%"


def _cm(value: float | None) -> str:
    """A length (m) in centimetres to 0.1 cm (``0.024999999`` → ``"2.5 cm"``)."""
    return "n/a" if value is None else f"{round(100.0 * value, 1) + 0.0:.1f} cm"


def _count(value: Any) -> int | None:
    """A count (int) from an int or an integral float; ``None`` otherwise."""
    number = _number(value)
    return int(number) if number is not None and number.is_integer() else None


def recommend_a_h(
    history: Sequence[Mapping[str, Any]],
    current_a_h: float,
    *,
    step: float = 0.005,
    lo: float = 0.0,
    hi: float = 0.3,
    zone: tzinfo = UTC,
) -> dict[str, Any]:
    """Recommend the next free-band radius ``a_h`` (m) by the rule of the module docstring.

    Parameters
    ----------
    history
        Session metrics (see the module docstring), oldest first.
    current_a_h
        The free-band radius in use (m).
    step
        Change per recommendation (m), ≥ 0.
    lo, hi
        Limits of the recommendation (m), ``lo ≤ hi``.
    zone
        The clinic's time zone, for the day a session is named by.

    Returns
    -------
    dict
        ``recommended_a_h`` (m, within ``[lo, hi]``), ``change`` (``"widen"``,
        ``"narrow"`` or ``"keep"``: the clipped value against ``current_a_h``), ``reason``
        (a sentence for the therapist with the numbers the decision rests on: lengths in
        cm to 0.1 cm, times in %, a session by its number in ``history`` from 1 and its
        day, never its ``id``) and ``based_on`` (the ``id``,
        or the index in ``history``, of each session the decision looked at, oldest
        first).
    """
    for name, value in (("current_a_h", current_a_h), ("step", step), ("lo", lo), ("hi", hi)):
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value!r} must be finite")
    if step < 0.0:
        raise ValueError(f"step = {step!r} must be ≥ 0")
    if lo > hi:
        raise ValueError(f"lo = {lo!r} must not exceed hi = {hi!r}")

    flat = [(_label(e, i), _name(e, i, zone), _flat(e)) for i, e in enumerate(history)]
    finished = [(label, name, e) for label, name, e in flat if _finished(e)]

    def result(rule: Change, why: str, based_on: list[Any]) -> dict[str, Any]:
        delta = {"widen": step, "narrow": -step, "keep": 0.0}[rule]
        target = current_a_h + delta
        clipped = min(hi, max(lo, target))
        change: Change = "keep"
        if clipped > current_a_h + _EPS:
            change = "widen"
        elif clipped < current_a_h - _EPS:
            change = "narrow"
        limit = "upper" if clipped < target else "lower"
        if change == rule == "keep":
            reason = f"Keep a_h at {_cm(current_a_h)}: {why}."
        elif change == rule:
            reason = f"{rule.capitalize()} a_h from {_cm(current_a_h)} to {_cm(clipped)}"
            if abs(clipped - target) > _EPS:
                reason += f" (the {limit} limit; {_cm(target)} was due)"
            reason += f": {why}."
        elif change == "keep":
            reason = (
                f"Keep a_h at {_cm(current_a_h)}, the {limit} limit, although the rule says "
                f"{rule}: {why}."
            )
        else:
            reason = (
                f"Set a_h from {_cm(current_a_h)} to the {limit} limit {_cm(clipped)}, "
                f"outside which it was; the rule says {rule}: {why}."
            )
        return {
            "recommended_a_h": float(clipped),
            "change": change,
            "reason": reason,
            "based_on": based_on,
        }

    if len(finished) < _WIDEN_WINDOW:
        return result(
            "keep",
            f"not enough sessions of at least a minute yet ({len(finished)} of the "
            f"{_WIDEN_WINDOW} needed; shorter or unfinished ones are not counted)",
            [label for label, _, _ in finished],
        )

    last3 = finished[-_WIDEN_WINDOW:]
    last2 = finished[-_NARROW_WINDOW:]

    # narrowing: either of the last 2 had a safety stop or little time in the free band
    causes: list[str] = []
    for _, name, e in last2:
        stops, hdr = _count(e.get("safety_stops")), _hdr(e)
        if stops is not None and stops >= 1:
            plural = "safety stop" if stops == 1 else "safety stops"
            causes.append(f"session {name} had {stops} {plural}")
        if hdr is not None and hdr < HDR_NARROW_BELOW and _number(e.get("a_h")) != 0.0:
            causes.append(
                f"session {name} spent {_pct(hdr)} of the time in H-DR "
                f"(below {_pct(HDR_NARROW_BELOW)})"
            )
    if causes:
        return result("narrow", "; ".join(causes), [label for label, _, _ in last2])

    # widening: all of the last 3 in the free band, without stops, with a small error
    hdrs = [_hdr(e) for _, _, e in last3]
    stops_list = [_count(e.get("safety_stops")) for _, _, e in last3]
    errors = [_number(e.get("rms_error_m")) for _, _, e in last3]
    bands = [_number(e.get("a_h")) for _, _, e in last3]
    limits = [RMS_WIDEN_FACTOR * (b if b is not None else current_a_h) for b in bands]
    labels = [label for label, _, _ in last3]
    names = [name for _, name, _ in last3]
    widen = all(
        h is not None and h >= HDR_WIDEN_AT and s == 0 and r is not None and r <= lim + _EPS
        for h, s, r, lim in zip(hdrs, stops_list, errors, limits, strict=True)
    )
    # "within"/"over" said in words: to 0.1 cm an error just over its limit reads as equal
    errors_text = ", ".join(
        f"{_cm(r)} (limit {_cm(lim)})"
        if r is None
        else f"{_cm(r)} ({'within' if r <= lim + _EPS else 'over'} the {_cm(lim)} limit)"
        for r, lim in zip(errors, limits, strict=True)
    )
    stops_text = ", ".join("n/a" if c is None else str(c) for c in stops_list)
    numbers = (
        f"sessions {', '.join(names)} had {', '.join(_pct(h) for h in hdrs)} of the time in "
        f"H-DR; safety stops {stops_text}; RMS error {errors_text} (the typical distance "
        "from the path)"
    )
    wanted = (
        f"at least {_pct(HDR_WIDEN_AT)} of the time in H-DR (the free band), no safety stop "
        f"and an RMS error within {RMS_WIDEN_FACTOR:g} × a_h"
    )
    if widen:
        return result(
            "widen",
            f"each of the last {_WIDEN_WINDOW} sessions had {wanted}: {numbers}",
            labels,
        )
    return result(
        "keep",
        f"widening needs, in each of the last {_WIDEN_WINDOW} sessions, {wanted}; narrowing "
        f"needs a safety stop, or under {_pct(HDR_NARROW_BELOW)} of the time in H-DR, in one "
        f"of the last {_NARROW_WINDOW}. Neither holds: {numbers}",
        labels,
    )


def _per_minute(entry: Mapping[str, Any], key: str) -> float | None:
    """``entry[key]`` per minute of the entry's ``duration_s`` (``None`` when either is
    missing or the duration is not positive)."""
    value, duration = _number(entry.get(key)), _number(entry.get("duration_s"))
    if value is None or duration is None or duration <= 0.0:
        return None
    return 60.0 * value / duration


def progress_series(history: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """Per-metric series of ``history`` (oldest first), one value per entry, for plotting.

    Keys: ``session`` (``id`` or index), ``time_fraction_hdr`` (fraction of time in H-DR),
    ``rms_error_m`` (m), ``safety_stops`` (count), ``smoothness_sparc`` (dimensionless),
    ``work_patient_J`` (J), ``work_patient_J_per_min`` (J/min: the work over the session's
    ``duration_s``, comparable between sessions of different lengths), and ``a_h`` (m) when
    any entry records it. Every entry is included, whatever its state; a value an entry
    lacks is ``None``.
    """
    flat = [(_label(e, i), _flat(e)) for i, e in enumerate(history)]
    series: dict[str, list[Any]] = {
        "session": [label for label, _ in flat],
        "time_fraction_hdr": [_hdr(e) for _, e in flat],
        "rms_error_m": [_number(e.get("rms_error_m")) for _, e in flat],
        "safety_stops": [_count(e.get("safety_stops")) for _, e in flat],
        "smoothness_sparc": [_number(e.get("smoothness_sparc")) for _, e in flat],
        "work_patient_J": [_number(e.get("work_patient_J")) for _, e in flat],
        "work_patient_J_per_min": [_per_minute(e, "work_patient_J") for _, e in flat],
    }
    a_h = [_number(e.get("a_h")) for _, e in flat]
    if any(value is not None for value in a_h):
        series["a_h"] = a_h
    return series
