"""Errors next to their field and in view, and the actions within reach (issue 23): the new
session's Start button is on screen without scrolling at 1280x800 (it was below the fold) and
at 768x1024; a refused start is scrolled into view; the patient page's out-of-range a_h
message sits right under its field and is scrolled into view."""

from __future__ import annotations

from playwright.sync_api import Locator, Page, expect

from tests.server.insight_sessions import add_patient
from tests.web.conftest import Stack, sign_in, wait_until
from tests.web.test_dashboard import _api, _new_patient
from tests.web.widths import each_width, screenshot


def _on_screen(locator: Locator) -> bool:
    """Whether the element lies wholly inside the viewport as the page is scrolled now (and
    is not covered at its centre by something else)."""
    inside: bool = locator.evaluate(
        """(e) => { const r = e.getBoundingClientRect();
             if (r.top < 0 || r.left < 0 || r.bottom > innerHeight || r.right > innerWidth)
               return false;
             const hit = document.elementFromPoint((r.left + r.right) / 2, (r.top + r.bottom) / 2);
             return hit === e || e.contains(hit); }"""
    )
    return inside


def test_start_is_within_reach_without_scrolling(rig_stack: Stack, tab: Page) -> None:
    with _api(rig_stack) as client:
        pid = _new_patient(client, "EV-1")
        wait_until(lambda: [r for r in client.get("/api/rigs").json() if r["online"]])
    sign_in(tab, rig_stack.base, path=f"/sessions/new?patient={pid}")
    for width in each_width(tab):
        start = tab.get_by_test_id("start")
        expect(start).to_be_enabled(timeout=30_000)
        assert tab.evaluate("window.scrollY") == 0
        assert _on_screen(start), width
        assert _on_screen(tab.get_by_test_id("prepare")), width
        screenshot(tab, f"new-session-start-{width}", full=False)
        # Scrolled to the end of the form, Start is still there (and not covering the fields).
        tab.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        assert _on_screen(start), width
        # A field's problem under the field; Start says why it is off.
        tab.get_by_label("Speed: seconds per repetition").fill("0")
        problem = tab.get_by_test_id("problem-period")
        expect(problem).to_be_visible()
        assert _on_screen(tab.get_by_test_id("start-blocked")), width
        expect(tab.get_by_test_id("start-blocked")).to_contain_text("Start is off until")
        tab.get_by_label("Speed: seconds per repetition").fill("8")


def test_the_a_h_error_is_under_its_field_and_in_view(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="EV-2")
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    for width in each_width(tab):
        number = tab.get_by_test_id("ah-number")
        number.fill("45")
        error = tab.get_by_test_id("ah-error")
        expect(error).to_contain_text("a_h must be from 0 to 30 cm; 45 cm is out of range.")
        tab.wait_for_function(
            "(e) => { const r = e.getBoundingClientRect();"
            " return r.top >= 0 && r.bottom <= innerHeight; }",
            arg=error.element_handle(),
        )
        # Right under the field: nothing between them but the gap.
        gap = tab.evaluate(
            """([f, e]) => e.getBoundingClientRect().top
                 - f.closest('.ah-inputs').getBoundingClientRect().bottom""",
            [number.element_handle(), error.element_handle()],
        )
        assert 0 <= gap <= 24, gap
        screenshot(tab, f"patient-ah-error-{width}", full=False)
        number.fill("2")
