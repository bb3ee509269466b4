"""Safety-stop forensics: for every safety stop, emergency stop and fault of a session, what
tripped, the value against its limit, the samples from 2 s before to 1 s after at full rate,
and one sentence in words.

Causes (``cause``) by the rig's event: ``region`` (the hand entered SS-SR: distance to the
desired point against ``a_t`` in force), ``speed`` (hand speed against the speed limit),
``force`` (measured human force against the force limit, 5 samples in a row), ``watchdog``
(``which``: ``stale sensor data``, ``loop`` — the loop stopped ticking —, ``overrun``,
``server link``, ``non-finite``, ``law``, ``internal``, ``stop escalation``) and
``emergency stop`` (the operator). The rig's own limits (speed, force, watchdogs:
:class:`RigLimits`) are read from what the rig reported with the session (a ``limits``
mapping in the snapshot of the stop's event or of the session's ``session_started``), and
otherwise are the rig runtime's documented defaults (``docs/deploy.md``; a test holds them
equal to the runtime's). The server never imports the runtime. Pure functions over samples
and event dicts, plus :func:`session_stops` that reads them from the database.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session

from controller.analysis.metrics import REGION_NAMES
from controller.law import ParameterError, radii
from server.insight.simdata import law_params
from server.sessions import service
from server.sessions.models import TherapySession

__all__ = [
    "AFTER_S",
    "BEFORE_S",
    "STOP_KINDS",
    "RigLimits",
    "braked_to",
    "classify",
    "explain",
    "session_stops",
    "stop_record",
    "summarise_stops",
]

#: Event kinds that get a record.
STOP_KINDS = ("safety_stop", "emergency_stop", "fault")
#: Window around the event (s).
BEFORE_S = 2.0
AFTER_S = 1.0
#: The hand counts as held still below this speed (m/s).
STILL_M_S = 0.02

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RigLimits:
    """The limits a rig enforces on its own, whatever the law or the server says (the
    defaults are the rig runtime's): ``speed`` of the hand (m/s); measured human ``force``
    (N) held for ``force_samples`` control periods; ``stale_s`` (s) without a new sensor
    stamp; ``watchdog_s`` (s) without a tick of the loop; ``link_grace_s`` (s) without the
    server's liveliness. ``source``: ``"rig"`` when the rig reported them, else
    ``"rig defaults"``."""

    speed: float = 2.0
    force: float = 80.0
    force_samples: int = 5
    stale_s: float = 0.005
    watchdog_s: float = 0.25
    link_grace_s: float = 10.0
    source: str = "rig defaults"

    @classmethod
    def reported(cls, *snapshots: Mapping[str, Any] | None) -> RigLimits:
        """The defaults with what the first snapshot holding a ``limits`` mapping says
        (positive finite numbers of the fields above; anything else is ignored)."""
        for snapshot in snapshots:
            given = (snapshot or {}).get("limits")
            if not isinstance(given, Mapping):
                continue
            values: dict[str, Any] = {}
            for f in fields(cls):
                value = given.get(f.name)
                if f.name == "source" or isinstance(value, bool):
                    continue
                if isinstance(value, int | float) and 0.0 < float(value) < float("inf"):
                    values[f.name] = int(value) if f.name == "force_samples" else float(value)
            if values:
                return replace(cls(), source="rig", **values)
        return cls()


def classify(kind: str, detail: str) -> tuple[str, str]:
    """``(cause, which)`` of an event from its kind and the rig's detail text."""
    text = detail.lower()
    if kind == "emergency_stop":
        return "emergency stop", "operator"
    if "ss-sr" in text:
        return "region", "SS-SR"
    if "speed limit" in text or ("m/s in the stop" in text):
        return (
            ("speed", "speed limit") if kind == "safety_stop" else ("watchdog", "stop escalation")
        )
    if "force limit" in text:
        return "force", "force limit"
    for needle, which in (
        ("stale", "stale sensor data"),
        ("watchdog", "loop"),
        ("not ticking", "loop"),
        ("overrun", "overrun"),
        ("link", "server link"),
        ("non-finite", "non-finite"),
        ("law fault", "law"),
        ("internal error", "internal"),
    ):
        if needle in text:
            return "watchdog", which
    return ("watchdog", "other") if kind == "fault" else ("other", text or kind)


def _speed(x: FloatArray, t: FloatArray) -> FloatArray:
    if x.shape[0] < 2:
        return np.zeros(x.shape[0])
    ok = np.all(np.diff(t) > 0)
    v = np.gradient(x, t, axis=0) if ok else np.gradient(x, axis=0) * 1e3
    out: FloatArray = np.hypot(v[:, 0], v[:, 1])
    return out


def params_at(row_params: Mapping[str, Any], changes: Sequence[Any], seq: int) -> dict[str, Any]:
    """The session's parameters in force at sample ``seq``: the starting values (the
    ``before`` of each later change) with every change up to ``seq`` applied."""
    params = dict(row_params)
    for change in reversed(changes):  # undo the changes after seq, newest first
        if change.seq > seq:
            params.update(change.params.get("before", {}))
    return params


#: How the rig reports the end of an emergency stop's braking (controller/runtime/core.py:
#: "braked to 0.011 m/s; motor power removed").
_BRAKED = re.compile(r"\bbraked to ([0-9]+(?:\.[0-9]+)?) m/s")


def braked_to(*details: str) -> float | None:
    """The hand's speed (m/s) when the rig ended an emergency stop's braking and removed
    motor power, as the rig measured and reported it in an event's ``detail`` (the first of
    ``details`` that says it), else ``None``. The one figure of an emergency stop's braking:
    the events list, the stop's sentence (dashboard and PDF) all show this one."""
    for detail in details:
        found = _BRAKED.search(detail or "")
        if found:
            return float(found.group(1))
    return None


def stop_record(
    event: Mapping[str, Any],
    samples: NDArray[np.void],
    params: Mapping[str, Any],
    *,
    step: int = 1,
    limits: RigLimits | None = None,
    follow_up: str = "",
) -> dict[str, Any]:
    """The record of one event (``kind``, ``detail``, ``seq``, ``t``) from the samples around
    it, the parameters then in force and the rig's ``limits`` (default: its defaults);
    ``step`` > 1 thins the window (plots); ``follow_up`` is the detail of the rig's second
    report of an emergency stop (motor power removed, with the speed it braked to)."""
    lim = limits or RigLimits()
    kind, detail = str(event.get("kind", "")), str(event.get("detail", ""))
    seq, t_event = int(event.get("seq", 0)), float(event.get("t", 0.0))
    cause, which = classify(kind, detail)
    try:
        law = law_params(params)
        band = radii(law).as_dict()
        speed_limit = min(float(law.speed_limit), lim.speed)
    except (ParameterError, TypeError, ValueError):
        band, speed_limit = {}, lim.speed
    t = np.asarray(samples["t"], dtype=np.float64)
    x = np.asarray(samples["x"], dtype=np.float64)
    x_des = np.asarray(samples["x_des"], dtype=np.float64)
    f_h = np.asarray(samples["f_h"], dtype=np.float64)
    f_allowed = np.asarray(samples["f_allowed"], dtype=np.float64)
    tau = np.asarray(samples["tau"], dtype=np.float64)
    distance = np.hypot(*(x - x_des).T) if samples.size else np.zeros(0)
    speed = _speed(x, t)
    force = np.hypot(*f_h.T) if samples.size else np.zeros(0)
    at = int(np.searchsorted(samples["seq"], seq)) if samples.size else 0
    at = min(max(at, 0), max(samples.size - 1, 0))
    if samples.size and int(samples["seq"][at]) != seq:  # no such sample: the nearest time
        at = int(np.argmin(np.abs(t - t_event)))
    have = samples.size > 0
    value: float | None = None
    limit: float | None = None
    unit = ""
    if cause == "region" and have:
        value, limit, unit = float(distance[at]), band.get("a_t"), "m"
    elif cause in ("speed",) and have:
        lo = max(0, at - 5)
        value, limit, unit = float(np.max(speed[lo : at + 1])), speed_limit, "m/s"
    elif cause == "force" and have:
        lo = max(0, at - lim.force_samples)
        value, limit, unit = float(np.min(force[lo : at + 1])), lim.force, "N"
    elif cause == "watchdog" and which == "stale sensor data":
        limit, unit = lim.stale_s, "s"
    elif cause == "watchdog" and which == "loop":
        limit, unit = lim.watchdog_s, "s"
    elif cause == "watchdog" and which == "server link":
        limit, unit = lim.link_grace_s, "s"
    before = t_event - BEFORE_S
    after = t_event + AFTER_S
    inside = (t >= before - 1e-9) & (t <= after + 1e-9)
    idx = np.flatnonzero(inside)[:: max(1, step)]
    after_idx = np.flatnonzero((t > t_event) & inside)
    state = {
        "distance_m": float(distance[at]) if have else None,
        "speed_m_s": float(speed[at]) if have else None,
        "force_N": float(force[at]) if have else None,
        "region": REGION_NAMES[int(samples["region"][at])]
        if have and int(samples["region"][at]) < len(REGION_NAMES)
        else None,
        "max_distance_m": float(np.max(distance[inside])) if np.any(inside) else None,
        "max_speed_after_m_s": float(np.max(speed[after_idx])) if after_idx.size else None,
        "speed_end_m_s": float(speed[after_idx[-1]]) if after_idx.size else None,
        "braked_to_m_s": braked_to(detail, follow_up) if kind == "emergency_stop" else None,
    }
    record: dict[str, Any] = {
        "kind": kind,
        "detail": detail,
        "seq": seq,
        "t": t_event,
        "cause": cause,
        "which": which,
        "value": value,
        "limit": limit,
        "unit": unit,
        "radii": band,
        "limits_from": lim.source,
        "at_stop": state,
        "window": {
            "t0": before,
            "t1": after,
            "samples": int(np.count_nonzero(inside)),
            "step": max(1, step),
            "t": np.round(t[idx] - t_event, 4).tolist(),
            "x": np.round(x[idx], 5).tolist(),
            "x_des": np.round(x_des[idx], 5).tolist(),
            "distance_m": np.round(distance[idx], 5).tolist(),
            "region": samples["region"][idx].astype(int).tolist(),
            "f_h_N": np.round(force[idx], 3).tolist(),
            "f_allowed_N": np.round(np.hypot(*f_allowed[idx].T), 3).tolist() if idx.size else [],
            "tau_Nm": np.round(tau[idx], 3).tolist(),
            "speed_m_s": np.round(speed[idx], 4).tolist(),
        },
    }
    record["explanation"] = explain(record)
    return record


def _cm(metres: float | None) -> str:
    return "?" if metres is None else f"{100.0 * metres:.0f} cm"


def explain(record: Mapping[str, Any]) -> str:
    """One sentence in words: what the patient did, what tripped, what the robot did."""
    s = record.get("at_stop", {})
    cause, which = record.get("cause"), record.get("which")
    dist, speed, force = s.get("distance_m"), s.get("speed_m_s"), s.get("force_N")
    end, braked = s.get("speed_end_m_s"), s.get("braked_to_m_s")
    if braked is not None:
        robot = f"the robot braked the hand to {braked:.3f} m/s and removed motor power"
    elif end is None:
        robot = "the robot stopped the exercise"
    elif end <= STILL_M_S:
        robot = "the robot held still"
    else:
        robot = f"the robot braked the hand to {end:.2f} m/s"
    if cause == "region":
        push = f" with {force:.0f} N" if force is not None and force >= 1.0 else ""
        pace = f" at {speed:.1f} m/s" if speed is not None else ""
        return f"Pushed {_cm(dist)} off the path{pace}{push}; {robot}."
    if cause == "speed":
        value, limit = record.get("value"), record.get("limit")
        return (
            f"The hand moved at {value or 0.0:.2f} m/s, over the {limit or 0.0:.1f} m/s limit, "
            f"{_cm(dist)} from the path; {robot}."
        )
    if cause == "force":
        value, limit = record.get("value"), record.get("limit")
        return (
            f"The patient pushed with {value or 0.0:.0f} N, over the {limit or 0.0:.0f} N "
            f"limit; {robot}."
        )
    if cause == "emergency stop":
        return f"Emergency stop pressed; {robot}."
    if cause == "watchdog":
        words = {
            "stale sensor data": "the force and position sensors stopped updating",
            "loop": "the control loop stopped running on time",
            "overrun": "the control loop overran its period repeatedly",
            "server link": "the link to the session server was lost",
            "non-finite": "a sensor sent an invalid (non-numeric) value",
            "law": "the control law could not compute a torque",
            "internal": "the controller met an internal error",
            "stop escalation": "the hand kept moving fast during the stop",
        }.get(str(which), "the controller reported a fault")
        return f"A fault: {words}; {robot}."
    return f"Stopped ({record.get('detail') or record.get('kind')}); {robot}."


def _stop_events(events: list[Any]) -> list[Any]:
    """The events that get a record: stops and faults, but not the rig's second report of
    one emergency stop (motor power removed once the hand is braked), which the first
    record's window already shows."""
    return [e for e, _ in _stops_with_follow_up(events)]


def _stops_with_follow_up(events: list[Any]) -> list[tuple[Any, str]]:
    """Each event of :func:`_stop_events` with the detail of its emergency stop's second
    report ("" when none)."""
    out: list[tuple[Any, str]] = []
    last = ""
    for e in events:
        if e.kind == "reset":
            last = ""
        elif e.kind in STOP_KINDS:
            if e.kind == last == "emergency_stop":
                if out and not out[-1][1]:
                    out[-1] = (out[-1][0], str(e.detail or ""))
            else:
                out.append((e, ""))
            last = e.kind
    return out


def session_stops(db: Session, row: TherapySession, *, step: int = 1) -> list[dict[str, Any]]:
    """Every stop and fault of a stored session, with its window of samples."""
    all_events = service.events_of(db, row.id)
    events = _stops_with_follow_up(all_events)
    if not events:
        return []
    started = next((e.snapshot for e in all_events if e.kind == "session_started"), None)
    changes = service.param_changes_of(db, row.id)
    out: list[dict[str, Any]] = []
    for e, follow_up in events:
        lo = max(0, e.seq - int(BEFORE_S * 1000) - 50)
        hi = e.seq + int(AFTER_S * 1000) + 50
        samples = service.load_samples(db, row.id, lo, hi)
        params = params_at(row.params or {}, changes, e.seq)
        event = {"kind": e.kind, "detail": e.detail, "seq": e.seq, "t": e.t}
        limits = RigLimits.reported(e.snapshot, started)
        out.append(
            stop_record(event, samples, params, step=step, limits=limits, follow_up=follow_up)
        )
    return out


def summarise_stops(
    per_session: Sequence[tuple[TherapySession, list[dict[str, Any]]]],
) -> dict[str, Any]:
    """How often and why across sessions: counts by cause, stops per session and per hour
    of recorded exercise, and each session's stops without their windows."""
    causes: Counter[str] = Counter()
    hours = 0.0
    sessions: list[dict[str, Any]] = []
    for row, stops in per_session:
        duration = float((row.metrics or {}).get("duration_s") or 0.0)
        hours += duration / 3600.0
        for stop in stops:
            causes[str(stop["cause"])] += 1
        sessions.append(
            {
                "session_id": row.id,
                "started_at": row.started_at.isoformat() if row.started_at else None,
                "state": row.state,
                "duration_s": duration,
                "stops": [{k: v for k, v in s.items() if k != "window"} for s in stops],
            }
        )
    total = sum(causes.values())
    with_stops = sum(1 for s in sessions if s["stops"])
    return {
        "sessions": len(sessions),
        "sessions_with_stops": with_stops,
        "stops": total,
        "by_cause": dict(causes.most_common()),
        "per_session": total / len(sessions) if sessions else 0.0,
        "per_hour": total / hours if hours > 0 else None,
        "most_common": causes.most_common(1)[0][0] if causes else None,
        "history": sessions,
        "summary": _summary_sentence(total, len(sessions), causes),
    }


def _summary_sentence(total: int, sessions: int, causes: Counter[str]) -> str:
    if sessions == 0:
        return "No sessions yet."
    in_sessions = f"{sessions} session" + ("" if sessions == 1 else "s")
    if total == 0:
        return f"No safety stop in {in_sessions}."
    words = {
        "region": "pushed off the path",
        "speed": "moved too fast",
        "force": "pushed too hard",
        "watchdog": "controller faults",
        "emergency stop": "emergency stops",
    }
    parts = ", ".join(f"{n} {words.get(c, c)}" for c, n in causes.most_common())
    stops = f"{total} stop" + ("" if total == 1 else "s")
    return f"{stops} in {in_sessions}: {parts}."
