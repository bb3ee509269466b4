"""The 3D view's "Software WebGL rendering detected" (issue 23): viser's notification,
which stayed over the scene's corner until closed, is not drawn; the dashboard says it once,
small, under the view (outside the scene), at 1280 and 768 px; the view opened on its own
says it in one small line in its corner. Headless Chromium draws WebGL in software
(SwiftShader), as a clinic's tablet without graphics acceleration does."""

from __future__ import annotations

import uuid

import httpx
from playwright.sync_api import Page, expect

from controller.law.presets import SIM_DEFAULT
from controller.protocol import Exercise
from server.db import utcnow
from server.rigs.models import Rig
from server.sessions.models import SessionState, TherapySession
from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot

TITLE = "Software WebGL rendering detected"
#: Software WebGL on a loaded 2-core machine takes a while to start viser's client.
SLOW = 90_000


def _session(stack: Stack) -> str:
    """A completed session of a new patient on rig ``rig-v`` (its live page has the view)."""
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        stage = client.get("/api/stages").json()[0]["id"]
        body = {"code": "V-1", "name": "Vera Viewer", "stage_id": stage, "a_h": 0.03}
        created = client.post("/api/patients", json=body)
        assert created.status_code == 201, created.text
        pid = int(created.json()["id"])
    sid = str(uuid.uuid4())
    with stack.app.state.db.writer() as db:
        db.add(Rig(id="rig-v"))
        now = utcnow()
        db.add(
            TherapySession(
                id=sid, patient_id=pid, rig_id="rig-v", exercise=Exercise().model_dump(),
                params=SIM_DEFAULT.replace(a_h=0.03).to_dict(),
                state=SessionState.COMPLETED.value, reason="test", created_at=now,
                started_at=now, ended_at=now, created_by="tina",
            )
        )  # fmt: skip
        db.commit()
    return sid


def test_software_webgl_is_said_once_beside_the_view_not_over_it(stack: Stack, tab: Page) -> None:
    sid = _session(stack)
    sign_in(tab, stack.base, path=f"/sessions/{sid}/live")
    for width in each_width(tab):
        tab.get_by_test_id("viewer-toggle").click()
        view = tab.get_by_test_id("viewer-frame")
        note = tab.get_by_test_id("viewer-software")
        expect(note).to_have_text(
            "This device draws the 3D view in software (no graphics acceleration): it may be "
            "slow. Hide it if the page lags.",
            timeout=SLOW,
        )
        expect(note).to_have_count(1)
        frame = tab.frame_locator("[data-testid=viewer-frame]")
        # viser made its notification (the page took it out before it was drawn)...
        hidden = frame.locator("[data-rehab-hidden=software-webgl]")
        expect(hidden).to_have_count(1)
        expect(hidden).to_contain_text(TITLE)
        expect(hidden).to_be_hidden()
        # ... and nothing of it, nor the stand-alone page's line, is over the scene.
        expect(frame.get_by_text(TITLE)).to_be_hidden()
        expect(frame.locator("[data-rehab-note]")).to_have_count(0)
        below = note.bounding_box()
        box = view.bounding_box()
        assert below is not None and box is not None
        assert below["y"] >= box["y"] + box["height"], (below, box)  # under the view
        assert below["height"] < 60, below  # one or two short lines
        note.scroll_into_view_if_needed()
        screenshot(tab, f"viewer-software-note-{width}", full=False)


def test_the_view_on_its_own_says_it_in_its_corner(stack: Stack, tab: Page) -> None:
    _session(stack)
    sign_in(tab, stack.base)
    tab.goto(stack.url("/viewer/rig-v/"))
    tab.set_viewport_size({"width": 1280, "height": 800})
    corner = tab.locator("[data-rehab-note=software-webgl]")
    expect(corner).to_have_text(
        "Drawn in software (no graphics acceleration): it may be slow.", timeout=SLOW
    )
    expect(tab.locator("[data-rehab-hidden=software-webgl]")).to_be_hidden()
    box = corner.bounding_box()
    assert box is not None and box["height"] < 30 and box["y"] > 800 - 40, box
    screenshot(tab, "viewer-software-corner-1280", full=False)
