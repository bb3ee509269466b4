"""A busy rig is named by its session's patient and start time (issue 23), not a session
UUID: on the new-session page for a therapist ("Ada Lovelace (BR-1)'s session, started
09:12"), on the engineers' rigs table without the patient (engineers never read patient
names, and the rigs API leaves the name out for them); at 1280 and 768 px."""

from __future__ import annotations

import re

import httpx
from playwright.sync_api import Page, expect

from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, sign_in, wait_until
from tests.web.test_dashboard import _api, _new_patient
from tests.web.widths import each_width, screenshot

UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}")
STARTED = re.compile(r", started (\d\d:\d\d)$")


def test_a_busy_rig_is_named_by_patient_and_start(rig_stack: Stack, tab: Page) -> None:
    with _api(rig_stack) as client:
        busy = _new_patient(client, "BR-1")
        other = _new_patient(client, "BR-2")
        wait_until(lambda: [r for r in client.get("/api/rigs").json() if r["online"]])
        r = client.post("/api/sessions", json={"patient_id": busy, "rig_id": "rig-web"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        rig = wait_until(
            lambda: next(
                (x for x in client.get("/api/rigs").json() if x["session_id"] == sid), None
            ),
            timeout=30,
        )
        assert rig["session_patient"] == "Ada Lovelace (BR-1)"
        assert rig["session_started_at"] is not None
    with httpx.Client(base_url=rig_stack.base) as engineer:
        engineer.post("/api/auth/login", json={"username": "erin", "password": PASSWORD})
        [seen] = [x for x in engineer.get("/api/rigs").json() if x["id"] == "rig-web"]
        assert seen["session_id"] == sid and seen["session_patient"] == ""
    sign_in(tab, rig_stack.base, path=f"/sessions/new?patient={other}")
    for width in each_width(tab):
        link = tab.get_by_test_id("busy-rig-web")
        expect(link).to_contain_text("Ada Lovelace (BR-1)'s session, started ")
        assert STARTED.search(link.inner_text()), link.inner_text()
        assert link.get_attribute("href") == f"/sessions/{sid}/live"
        assert not UUID.search(tab.get_by_test_id("rig-picker").inner_text())
        screenshot(tab, f"busy-rig-new-session-{width}", full=False)
    tab.context.clear_cookies()
    sign_in(tab, rig_stack.base, username="erin", path="/engineering")
    cell = tab.get_by_test_id("rig-session-rig-web")
    expect(cell).to_contain_text("a session, started ")
    assert "Ada" not in cell.inner_text() and not UUID.search(cell.inner_text())
    screenshot(tab, "busy-rig-engineering-768", full=False)
