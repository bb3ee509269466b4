"""Leftovers of the dashboard's acceptance audit, in the browser: an engineer opening
/patients gets a message and a link, and the page asks the API for no patient data; the live
a_h form previews and sends the same value to 0.1 cm; the what-if says which a_h of the
session it shows (the one at the end); the recommendation's reason reads in cm with sessions
by number and day. Screenshots at 1280 and 768 px under build/screenshots/polish/."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from playwright.sync_api import Page, Request, ViewportSize, expect

from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, sign_in, wait_until

POLISH = Path(__file__).parents[2] / "build" / "screenshots" / "polish"
WIDTHS: tuple[tuple[str, ViewportSize], ...] = (
    ("1280", {"width": 1280, "height": 900}),
    ("768", {"width": 768, "height": 1024}),
)


def _shots(page: Page, name: str, ready: Callable[[], None]) -> list[Path]:
    """Full-page screenshots at each width of :data:`WIDTHS` (``<name>-<width>.png``), each
    of the page loaded afresh at that width (charts are sized when drawn) and brought back
    to the state to show by ``ready``."""
    POLISH.mkdir(parents=True, exist_ok=True)
    paths = []
    for width, size in WIDTHS:
        page.set_viewport_size(size)
        page.reload()
        ready()
        page.evaluate("window.scrollTo(0, 0)")
        path = POLISH / f"{name}-{width}.png"
        page.screenshot(path=str(path), full_page=True, timeout=60_000)
        paths.append(path)
    return paths


def _api_requests(page: Page, prefix: str) -> list[str]:
    """The URLs of the page's requests whose path starts with ``prefix`` (grows as it goes)."""
    seen: list[str] = []

    def check(request: Request) -> None:
        path = "/" + request.url.split("://", 1)[-1].split("/", 1)[-1]
        if path.startswith(prefix):
            seen.append(request.url)

    page.on("request", check)
    return seen


def test_an_engineer_on_patients_is_told_where_to_go_and_no_patient_data_is_asked(
    stack: Stack, tab: Page
) -> None:
    asked = _api_requests(tab, "/api/patients")
    failed: list[str] = []  # once signed in (before, /api/auth/me answers 401)
    sign_in(tab, stack.base, username="erin", path="/signin?next=%2Fpatients")
    tab.on("response", lambda r: failed.append(r.url) if r.status >= 400 else None)
    expect(tab).to_have_url(stack.url("/patients"))
    message = tab.get_by_test_id("not-for-engineers")
    expect(message).to_contain_text(
        "Patient records are for therapists and admins; engineers see rigs on the Rigs page"
    )
    _shots(tab, "engineer-patients", lambda: expect(message).to_be_visible())
    # The same on a full load of /patients (the bundle starts no request for the list).
    tab.goto(stack.url("/patients"))
    expect(message).to_be_visible()
    link = message.get_by_role("link", name="Rigs page")
    link.click()
    expect(tab).to_have_url(stack.url("/engineering"))
    expect(tab.get_by_test_id("rig-table")).to_be_visible()
    # The navigation offers no Patients link to an engineer.
    nav = tab.get_by_role("navigation", name="Main")
    expect(nav.get_by_role("link", name="Patients")).to_have_count(0)
    assert asked == [], asked
    assert failed == [], failed


def test_the_live_a_h_form_previews_and_sends_the_same_tenth_of_a_cm(
    rig_stack: Stack, tab: Page
) -> None:
    """2.55 cm is shown, sent and taken as 2.6 cm (rounded half up to 0.1 cm as on the
    patient's page), not previewed as "2.5" and sent as 0.0255 m."""
    from tests.web.test_live import running_session

    stack = rig_stack
    assert stack.rig is not None
    core: Any = stack.rig.core
    session = running_session(stack)
    sent: list[dict[str, Any]] = []
    tab.on(
        "request",
        lambda q: (
            sent.append(json.loads(q.post_data or "{}"))
            if q.method == "PATCH" and "/api/patients/" in q.url
            else None
        ),
    )
    sign_in(tab, stack.base, path=f"/sessions/{session['id']}/live")

    def typed() -> None:
        expect(tab.get_by_test_id("rig-state")).to_have_text("running")
        tab.get_by_test_id("live-ah-number").fill("2.55")
        tab.get_by_test_id("live-ah-reason").fill("steadier today")
        wait_until(lambda: int(tab.get_by_test_id("live-samples").inner_text()) > 100)

    typed()
    expect(tab.get_by_test_id("live-ah-rounded")).to_contain_text("2.55 cm is sent as 2.6 cm")
    send = tab.get_by_test_id("live-ah-send")
    expect(send).to_have_text("Send a_h = 2.6 cm to the rig")
    expect(tab.get_by_test_id("live-ah-slider")).to_have_attribute(
        "aria-valuetext", "2.6 centimetres"
    )
    _shots(tab, "live-a_h-rounded", typed)
    send.click()
    expect(tab.get_by_test_id("live-ah-status")).to_contain_text("took a_h = 2.6 cm")
    assert [body["a_h"] for body in sent] == [0.026], sent
    wait_until(lambda: abs(core.params.a_h - 0.026) < 1e-12)
    expect(tab.get_by_test_id("live-ah")).to_have_text("2.6 cm")
    # A whole tenth needs no note; what is typed is what is sent.
    tab.get_by_test_id("live-ah-number").fill("3.1")
    expect(tab.get_by_test_id("live-ah-rounded")).to_have_count(0)
    expect(send).to_have_text("Send a_h = 3.1 cm to the rig")
    # The range holds for the value that is set: 30.04 cm is set as 30.0 cm, 30.05 is too wide.
    tab.get_by_test_id("live-ah-number").fill("30.04")
    expect(send).to_have_text("Send a_h = 30.0 cm to the rig")
    tab.get_by_test_id("live-ah-number").fill("30.05")
    expect(send).to_be_disabled()


def test_the_what_if_says_its_a_h_is_the_one_at_the_end_of_the_session(
    stack: Stack, tab: Page
) -> None:
    from tests.web.test_dashboard import _api, _new_patient, _stored_session

    with _api(stack) as client:
        pid = _new_patient(client, "W-7")
    sid = _stored_session(stack, pid, 10.0)
    sign_in(tab, stack.base, path=f"/sessions/{sid}")
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    card = tab.get_by_test_id("what-if")
    expect(card).to_contain_text("This session ran with a_h 3.0 cm throughout.")
    expect(card).not_to_contain_text("Session a_h")
    _shots(
        tab,
        "review-what-if",
        lambda: expect(tab.get_by_test_id("review")).to_have_attribute("data-ready", "yes"),
    )


def test_the_recommendation_reads_in_cm_with_sessions_by_number_and_day(
    stack: Stack, tab: Page
) -> None:
    import re

    from tests.server.test_dashboard_api import GOOD, add_finished_sessions
    from tests.web.test_dashboard import _api, _new_patient

    with _api(stack) as client:
        pid = _new_patient(client, "R-7")
    ids = add_finished_sessions(stack.app, pid, [GOOD, GOOD, GOOD])
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    reason = tab.get_by_test_id("recommendation-reason")
    expect(reason).to_contain_text("Widen a_h from 3.0 cm to 3.5 cm")
    text = reason.inner_text()
    assert re.search(r"sessions 1 \(\d+ \w{3}\), 2 \(\d+ \w{3}\), 3 \(\d+ \w{3}\)", text), text
    assert "RMS error 0.4 cm (within the 2.4 cm limit)" in text, text
    assert not any(i in text for i in ids) and not re.search(r"\d m\b|\d\.\d{2,}", text), text
    _shots(tab, "patient-recommendation", lambda: expect(reason).to_be_visible())


def test_a_next_that_names_another_site_signs_in_to_the_usual_page(stack: Stack, tab: Page) -> None:
    """``/signin?next=//example.com/x`` (a crafted link): signing in goes to the patients, never
    to the other site and never stuck on the sign-in with a browser error."""
    tab.goto(stack.url("/signin?next=//example.com/x"))
    tab.fill("input[name=username]", "tina")
    tab.fill("input[name=password]", PASSWORD)
    tab.click("button[type=submit]")
    tab.wait_for_url("**/patients", timeout=30_000)
    assert tab.url.startswith(stack.base)
    expect(tab.locator("body")).not_to_contain_text("replaceState")
