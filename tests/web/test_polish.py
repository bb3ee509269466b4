"""Leftovers of the dashboard's acceptance audit, in the browser: an engineer opening
/patients gets a message and a link, and the page asks the API for no patient data; the live
a_h form previews and sends the same value to 0.1 cm; the what-if says which a_h of the
session it shows (the one at the end); the recommendation's reason reads in cm with sessions
by number and day. Screenshots at 1280 and 768 px under build/screenshots/polish/."""

from __future__ import annotations

import json
from pathlib import Path

from playwright.sync_api import Page, Request, ViewportSize, expect

from tests.web.conftest import Stack, sign_in

POLISH = Path(__file__).parents[2] / "build" / "screenshots" / "polish"
WIDTHS: tuple[tuple[str, ViewportSize], ...] = (
    ("1280", {"width": 1280, "height": 900}),
    ("768", {"width": 768, "height": 1024}),
)


def _shots(page: Page, name: str) -> list[Path]:
    """Full-page screenshots at each width of :data:`WIDTHS` (``<name>-<width>.png``)."""
    POLISH.mkdir(parents=True, exist_ok=True)
    paths = []
    for width, size in WIDTHS:
        page.set_viewport_size(size)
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
        "Patient records are for therapists and admins; engineers see rigs on the Engineering page"
    )
    _shots(tab, "engineer-patients")
    # The same on a full load of /patients (the bundle starts no request for the list).
    tab.goto(stack.url("/patients"))
    expect(message).to_be_visible()
    link = message.get_by_role("link", name="Engineering page")
    link.click()
    expect(tab).to_have_url(stack.url("/engineering"))
    expect(tab.get_by_test_id("rig-table")).to_be_visible()
    # The navigation offers no Patients link to an engineer.
    nav = tab.get_by_role("navigation", name="Main")
    expect(nav.get_by_role("link", name="Patients")).to_have_count(0)
    assert asked == [], asked
    assert failed == [], failed
