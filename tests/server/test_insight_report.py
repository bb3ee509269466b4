"""The session report: rendered as a PDF through the API and read back with pdftotext."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from server.sessions import service
from server.sessions.models import TherapySession
from tests.server.insight_sessions import EDGE_RIDER, SPIKER, add_patient, add_rig, store_session

POPPLER = "pdftotext is missing: apt-get install -y poppler-utils (.ci/run installs it)"


def _text(pdf: Path, *args: str) -> str:
    tool = shutil.which("pdftotext")
    assert tool is not None, POPPLER
    return subprocess.run(
        [tool, "-layout", *args, str(pdf), "-"], check=True, capture_output=True, text=True
    ).stdout


def _pages(pdf: Path) -> int:
    tool = shutil.which("pdfinfo")
    assert tool is not None, POPPLER
    info = subprocess.run([tool, str(pdf)], check=True, capture_output=True, text=True).stdout
    return int(next(line.split()[-1] for line in info.splitlines() if line.startswith("Pages:")))


def test_the_report_has_every_section_the_stop_and_the_notes(
    app: FastAPI, therapist: TestClient, tmp_path: Path
) -> None:
    db = app.state.db
    pid = add_patient(db)
    store_session(db, pid, EDGE_RIDER, duration=10.0, first_seq=1_000, t0=10.0)
    sid = store_session(db, pid, SPIKER, duration=8.0, first_seq=90_000, t0=900.0)
    with db.sessions() as s:
        row = s.get(TherapySession, sid)
        assert row is not None
        new = {**row.params, "a_h": 0.025}
        service.apply_param_change(s, row, seq=92_000, t=902.0, params=new, user="tina",
                                   reason="wider after warm-up")  # fmt: skip
        s.commit()
    note = therapist.post(
        f"/api/sessions/{sid}/notes", json={"text": "Shoulder tired after 5 min."}
    )
    assert note.status_code == 201
    r = therapist.get(f"/api/sessions/{sid}/report.pdf")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF")
    pdf = tmp_path / "report.pdf"
    pdf.write_bytes(r.content)
    pages = _pages(pdf)
    assert 2 <= pages <= 6
    text = _text(pdf)
    for expected in (
        "Session report",
        "Ada Lovelace (P-77)",
        "Therapist",
        "Tina",
        "circle, size 10 cm, 10 cm, 8.0 s per repetition",
        "Parameters and live changes",
        "wider after warm-up",
        "The path",
        "Metrics",
        "Time in the free band (H-DR)",
        "moving on their own",
        "Safety stops",
        "the hand left the safe zone (SS-SR)",
        "free band a_h",  # the parameters in words, with their units
        "2.5 cm",
        "Pushed",
        "off the path",
        "Therapist's notes",
        "Shoulder tired after 5 min.",
        "Progress against earlier sessions",
        "(this)",
    ):
        assert expected in text, expected
    assert f"page {pages}" in _text(pdf, "-f", str(pages), "-l", str(pages))


def test_the_report_is_for_therapists_of_an_ended_session(
    app: FastAPI, therapist: TestClient, engineer: TestClient, admin: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, duration=3.0)
    assert engineer.get(f"/api/sessions/{sid}/report.pdf").status_code == 403
    assert admin.get(f"/api/sessions/{sid}/report.pdf").status_code == 200
    created = therapist.post(
        "/api/sessions", json={"patient_id": pid, "rig_id": add_rig(app.state.db), "start": False}
    ).json()
    refused = therapist.get(f"/api/sessions/{created['id']}/report.pdf")
    assert refused.status_code == 409 and "nothing to report" in refused.text
    missing = therapist.get("/api/sessions/00000000-0000-0000-0000-000000000000/report.pdf")
    assert missing.status_code == 404


@pytest.fixture(autouse=True)
def _poppler() -> None:
    assert shutil.which("pdftotext"), POPPLER


def test_the_report_gives_times_in_the_clinics_time_zone(
    app: FastAPI, therapist: TestClient, tmp_path: Path
) -> None:
    """``REHAB_TIMEZONE``: the report's times in the clinic's zone, named (a Sydney clinic's
    9 am session is not "22:00 UTC" of the day before)."""
    from datetime import UTC, datetime
    from zoneinfo import ZoneInfo

    db = app.state.db
    sid = store_session(db, add_patient(db), EDGE_RIDER, duration=6.0)
    started = datetime(2026, 12, 13, 22, 30, tzinfo=UTC)  # 09:30 on the 14th in Sydney
    with db.sessions() as s:
        row = s.get(TherapySession, sid)
        assert row is not None
        row.started_at = started
        s.commit()
    app.state.settings = app.state.settings.model_copy(update={"timezone": "Australia/Sydney"})
    r = therapist.get(f"/api/sessions/{sid}/report.pdf")
    assert r.status_code == 200, r.text
    pdf = tmp_path / "report.pdf"
    pdf.write_bytes(r.content)
    text = _text(pdf)
    local = started.astimezone(ZoneInfo("Australia/Sydney"))
    assert local.strftime("%Y-%m-%d %H:%M") == "2026-12-14 09:30"
    assert "2026-12-14 09:30 AEDT" in text, text[:600]
    assert "UTC" not in text


def test_the_report_the_api_and_the_glossary_say_the_same(
    app: FastAPI, therapist: TestClient, anonymous: TestClient, tmp_path: Path
) -> None:
    """One glossary and one computation (issue 23): a_i is where the robot pulls back hardest
    (the PDF said "the exercise starts to slow"), in the PDF and in the API's descriptions;
    an emergency stop braked to the speed the rig reported when it removed motor power, in the
    stop's sentence (dashboard and PDF alike) as in the rig's event (the sentence gave the
    hand's speed 1 s after the press: "0.07 m/s" against the event's "0.011 m/s")."""
    from server import glossary
    from tests.server.insight_sessions import ESTOP_BRAKED_M_S

    db = app.state.db
    sid = store_session(db, add_patient(db), EDGE_RIDER, duration=8.0, estop_at=5.0)
    stops = therapist.get(f"/api/sessions/{sid}/stops").json()["stops"]
    assert len(stops) == 1 and stops[0]["cause"] == "emergency stop"
    assert stops[0]["at_stop"]["braked_to_m_s"] == ESTOP_BRAKED_M_S
    braked = f"braked the hand to {ESTOP_BRAKED_M_S:.3f} m/s and removed motor power"
    assert braked in stops[0]["explanation"], stops[0]["explanation"]
    r = therapist.get(f"/api/sessions/{sid}/report.pdf")
    assert r.status_code == 200, r.text
    pdf = tmp_path / "report.pdf"
    pdf.write_bytes(r.content)
    text = " ".join(_text(pdf).split())
    assert braked in text and "starts to slow" not in text
    assert f"{glossary.RADII['a_i']} (a_i)" in text
    for key, (label, meaning) in glossary.METRICS.items():
        if key in ("work_patient_J", "safety_stops"):
            assert label in text and meaning in text, (label, meaning)
    assert glossary.STOP_CAUSES["emergency stop"] in text
    # The API's description of the radii: the same words.
    schemas = anonymous.get("/openapi.json").json()["components"]["schemas"]
    assert schemas["RadiiOut"]["properties"]["a_i"]["description"] == (
        f"a_i: {glossary.RADII['a_i']}, m"
    )
