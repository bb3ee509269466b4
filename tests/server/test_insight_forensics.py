"""Safety-stop forensics: a session with a spike has one stop with the right cause, value,
limit, explanation and its window of samples; stops across a patient's sessions."""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.insight.forensics import classify, explain
from tests.server.insight_sessions import EDGE_RIDER, SPIKER, add_patient, store_session


def test_a_spike_session_has_one_region_stop_with_its_window(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, SPIKER, duration=8.0, t0=100.0, first_seq=10_000)
    r = therapist.get(f"/api/sessions/{sid}/stops")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["count"] == 1
    stop = body["stops"][0]
    assert (stop["kind"], stop["cause"], stop["which"]) == ("safety_stop", "region", "SS-SR")
    assert 104.0 < stop["t"] < 104.6  # the spike starts 4 s into the exercise
    assert stop["unit"] == "m" and stop["limit"] == pytest.approx(stop["radii"]["a_t"])
    assert stop["value"] >= stop["limit"]  # the distance that tripped it
    window = stop["window"]
    assert window["samples"] == pytest.approx(3000, abs=2)  # 2 s + 1 s at 1 kHz
    assert len(window["t"]) == window["samples"]
    assert window["t"][0] == pytest.approx(-2.0, abs=2e-3)
    assert window["t"][-1] == pytest.approx(1.0, abs=2e-3)
    for key in ("x", "x_des", "distance_m", "region", "f_h_N", "f_allowed_N", "tau_Nm",
                "speed_m_s"):  # fmt: skip
        assert len(window[key]) == window["samples"], key
    assert max(window["f_h_N"]) > 100.0  # the spike is in the window
    assert 3 in window["region"] and window["region"][0] in (0, 1)
    assert stop["explanation"].startswith("Pushed ") and "off the path" in stop["explanation"]
    assert f"{100 * stop['at_stop']['distance_m']:.0f} cm" in stop["explanation"]
    thin = therapist.get(f"/api/sessions/{sid}/stops?step=10").json()["stops"][0]["window"]
    assert len(thin["t"]) == -(-window["samples"] // 10)  # every 10th sample
    assert engineer.get(f"/api/sessions/{sid}/stops").status_code == 200  # faults: engineers too


def test_stops_across_a_patients_sessions(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    pid = add_patient(app.state.db)
    store_session(app.state.db, pid, EDGE_RIDER, duration=5.0)
    store_session(app.state.db, pid, SPIKER, duration=8.0, first_seq=90_000, t0=900.0)
    r = therapist.get(f"/api/patients/{pid}/stops")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["sessions"] == 2 and body["sessions_with_stops"] == 1
    assert body["stops"] == 1 and body["by_cause"] == {"region": 1}
    assert body["most_common"] == "region"
    assert body["per_hour"] == pytest.approx(3600.0 / 13.0, rel=0.01)
    assert "1 pushed off the path" in body["summary"]
    assert [len(s["stops"]) for s in body["history"]] == [0, 1]
    assert "window" not in body["history"][1]["stops"][0]
    assert engineer.get(f"/api/patients/{pid}/stops").status_code == 403
    assert therapist.get("/api/patients/999999/stops").status_code == 404


@pytest.mark.parametrize(
    ("kind", "detail", "cause", "which"),
    [
        ("safety_stop", "entered SS-SR", "region", "SS-SR"),
        ("safety_stop", "speed limit", "speed", "speed limit"),
        ("safety_stop", "force limit", "force", "force limit"),
        ("fault", "stale sensor data", "watchdog", "stale sensor data"),
        ("fault", "loop watchdog expired: torque off", "watchdog", "loop"),
        ("fault", "lost link to the server", "watchdog", "server link"),
        ("fault", "hand at 2.40 m/s in the stop, above 2 m/s", "watchdog", "stop escalation"),
        ("emergency_stop", "emergency stop (category 1)", "emergency stop", "operator"),
    ],
)
def test_every_kind_of_stop_is_classified_and_explained(
    kind: str, detail: str, cause: str, which: str
) -> None:
    assert classify(kind, detail) == (cause, which)
    record = {
        "cause": cause,
        "which": which,
        "value": 2.4,
        "limit": 2.0,
        "at_stop": {"distance_m": 0.14, "speed_m_s": 1.1, "force_N": 30.0, "speed_end_m_s": 0.0},
    }
    sentence = explain(record)
    assert sentence.endswith("the robot held still.")
    if cause == "region":
        assert sentence == "Pushed 14 cm off the path at 1.1 m/s with 30 N; the robot held still."


def test_one_emergency_stop_gets_one_record() -> None:
    """The rig's second report of an emergency stop (motor power removed once braked) is the
    same stop: one record; a fault in the stop and a stop after a reset get their own."""
    from types import SimpleNamespace

    from server.insight.forensics import _stop_events

    kinds = ["session_started", "emergency_stop", "emergency_stop", "fault", "reset",
             "emergency_stop", "config_applied", "emergency_stop"]  # fmt: skip
    events = [SimpleNamespace(kind=k, n=i, detail="") for i, k in enumerate(kinds)]
    assert [e.n for e in _stop_events(events)] == [1, 3, 5]


def test_the_summary_counts_in_words() -> None:
    """ "1 stop in 1 session", "2 stops in 6 sessions": never "stop(s)" or "session(s)"."""
    from collections import Counter

    from server.insight.forensics import _summary_sentence

    assert _summary_sentence(0, 1, Counter()) == "No safety stop in 1 session."
    assert _summary_sentence(0, 6, Counter()) == "No safety stop in 6 sessions."
    assert (
        _summary_sentence(1, 1, Counter({"force": 1})) == "1 stop in 1 session: 1 pushed too hard."
    )
    two = _summary_sentence(2, 6, Counter({"region": 2}))
    assert two == "2 stops in 6 sessions: 2 pushed off the path."
