"""The rigs' status behind the emergency-stop bar says when it is stale (issue 22), in the
browser (real server, real simulated rig over Zenoh, Debian Chromium): while /api/rigs
fails, the bar keeps the running rig's button and says under it, in words, since when the
status was not updated and why; the button still stops the rig; once /api/rigs answers
again the warning goes. With no rig shown running the warning stands alone in the bar's
place. Only /api/rigs is made to fail (Playwright answers it with a 503 for this page): what
is tested is the page's reaction to a server that does not answer that poll."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import Page, Route, expect

from tests.web.conftest import Stack, sign_in
from tests.web.test_live import running_session
from tests.web.widths import each_width, screenshot

RIGS = "**/api/rigs"  # the list only: not /api/rigs/<id>/estop


def _unavailable(route: Route) -> None:
    route.fulfill(status=503, content_type="text/plain", body="Service Unavailable")


def _restore(page: Page) -> None:
    """Lets /api/rigs through again and waits for its first successful answer."""
    with page.expect_response(lambda r: r.url.endswith("/api/rigs") and r.status == 200):
        page.unroute(RIGS, _unavailable)


def test_a_stale_rig_status_is_said_under_the_estop_bar_and_cleared(
    rig_stack: Stack, tab: Page
) -> None:
    assert rig_stack.rig is not None
    running_session(rig_stack)
    sign_in(tab, rig_stack.base, path="/patients")
    bar = tab.locator(".estop-bar")
    button = tab.get_by_test_id("estop-rig-web")
    warning = tab.get_by_test_id("rig-status-stale")
    expect(button).to_be_visible()
    expect(warning).to_have_count(0)

    # The server stops answering the poll: after 3 s the bar says so, and keeps the button.
    tab.route(RIGS, _unavailable)
    expect(bar.get_by_test_id("rig-status-stale")).to_contain_text(
        "Rig status not updated for", timeout=15_000
    )
    expect(warning).to_contain_text("the server answered 503 (Service Unavailable)")
    expect(warning).to_contain_text(
        "The emergency stop button still sends (each press says whether the server "
        "confirmed it); check the robot."
    )
    expect(button).to_be_visible()
    for width in each_width(tab, reload=False):
        tab.evaluate("window.scrollTo(0, 0)")
        expect(warning).to_be_visible()
        screenshot(tab, f"rig-status-stale-running-{width}", full=False)
        w, b = warning.bounding_box(), button.bounding_box()
        assert w and b and w["y"] >= b["y"] + b["height"], (w, b)  # under the buttons

    expect(warning).to_contain_text(re.compile(r"not updated for ([5-9]|\d\d) s"))  # it counts on

    # What it says is true: the button still stops the rig while the status is stale.
    button.click()
    expect(tab.get_by_test_id("estop-result")).to_contain_text("emergency stop confirmed")
    core: Any = rig_stack.rig.core
    assert core.state.value == "estop"
    expect(warning).to_be_visible()  # the poll still fails: still stale

    # The poll answers again: the page shows the new state, the warning is gone.
    _restore(tab)
    expect(tab.get_by_test_id("latched-rig-web")).to_contain_text("rig-web is in emergency stop")
    expect(warning).to_have_count(0)


def test_a_stale_status_with_no_rig_running_stands_alone(stack: Stack, tab: Page) -> None:
    with tab.expect_response(lambda r: r.url.endswith("/api/rigs") and r.status == 200):
        sign_in(tab, stack.base, path="/patients")
    expect(tab.get_by_test_id("patient-table")).to_be_visible()
    warning = tab.get_by_test_id("rig-status-stale")
    tab.route(RIGS, _unavailable)
    expect(warning).to_contain_text("Rig status not updated for", timeout=15_000)
    expect(warning).to_contain_text(
        "A rig started since would have no emergency stop button here; check the robots."
    )
    expect(tab.locator(".estop-bar")).to_have_count(0)
    for width in each_width(tab, reload=False):
        tab.evaluate("window.scrollTo(0, 0)")
        screenshot(tab, f"rig-status-stale-alone-{width}", full=False)
        w, top = warning.bounding_box(), tab.locator("header.top").bounding_box()
        assert w and top and w["y"] + w["height"] <= top["y"] + 0.5, (w, top)  # above the top bar
    _restore(tab)
    expect(warning).to_have_count(0)
