"""The 3D view pauses while out of sight (issue 23): its card scrolled out of the viewport,
or the tab hidden, the viewer's iframe is unmounted (its WebSocket closes, so the server's
viser view loses its viewer) and a placeholder of the same height holds its place; back in
sight, the iframe is there again and viser's client draws the scene again. At 1280 and
768 px, with screenshots."""

from __future__ import annotations

from playwright.sync_api import Page, expect

from server.viewer.router import live_view
from tests.web.conftest import Stack, sign_in, wait_until
from tests.web.test_viewer_note import SLOW, _session
from tests.web.widths import each_width, screenshot

PAUSED = "3D view paused while out of sight"


def _viewers(stack: Stack) -> int:
    view = live_view(stack.app, "rig-v")
    return view.viewers if view is not None else 0


def _scene_is_live(tab: Page, stack: Stack) -> None:
    """The frame is mounted, viser's client drew its canvas and the server's view counts its
    connection (the panel's first line comes from the server over it)."""
    expect(tab.get_by_test_id("viewer-frame")).to_have_count(1)
    expect(tab.get_by_test_id("viewer-paused")).to_have_count(0)
    frame = tab.frame_locator("[data-testid=viewer-frame]")
    expect(frame.locator("canvas").first).to_be_attached(timeout=SLOW)
    expect(frame.get_by_text("rig-v").first).to_be_visible(timeout=SLOW)
    wait_until(lambda: _viewers(stack) == 1, timeout=SLOW / 1000)


def _paused(tab: Page, stack: Stack) -> None:
    """The placeholder holds the frame's place and the view's connection is closed."""
    expect(tab.get_by_test_id("viewer-paused")).to_have_text(PAUSED)
    expect(tab.get_by_test_id("viewer-frame")).to_have_count(0)
    wait_until(lambda: _viewers(stack) == 0, timeout=30.0)


def _tab_hidden(tab: Page, hidden: bool) -> None:
    """The page's visibility as when the therapist switches tabs (headless Chromium keeps a
    background page visible): ``document.visibilityState`` and its event."""
    tab.evaluate(
        """hidden => {
            Object.defineProperty(document, 'visibilityState',
                {value: hidden ? 'hidden' : 'visible', configurable: true});
            document.dispatchEvent(new Event('visibilitychange'));
        }""",
        hidden,
    )


def test_the_view_pauses_out_of_sight_and_comes_back(stack: Stack, tab: Page) -> None:
    sid = _session(stack)
    sign_in(tab, stack.base, path=f"/sessions/{sid}/live")
    for width in each_width(tab):
        tab.get_by_test_id("viewer-toggle").click()
        slot = tab.locator(".viewer-slot")
        slot.scroll_into_view_if_needed()
        _scene_is_live(tab, stack)
        shown = slot.bounding_box()
        assert shown is not None
        screenshot(tab, f"viewer-in-sight-{width}", full=False)

        # Scrolled out of the viewport: the frame goes, the placeholder (same height) shows.
        tab.evaluate("window.scrollTo(0, 0)")
        _paused(tab, stack)
        paused = tab.get_by_test_id("viewer-paused").bounding_box()
        assert paused is not None
        assert abs(paused["height"] - shown["height"]) < 1, (paused, shown)
        screenshot(tab, f"viewer-paused-{width}", full=True)

        # Back in view: the viewer's iframe is there again and its scene loads.
        slot.scroll_into_view_if_needed()
        _scene_is_live(tab, stack)

        # The tab hidden (as when the therapist switches tabs), then shown again.
        _tab_hidden(tab, True)
        _paused(tab, stack)
        _tab_hidden(tab, False)
        _scene_is_live(tab, stack)
        # Hidden by its switch, so that the next width starts as a user would.
        tab.get_by_test_id("viewer-toggle").click()
        expect(tab.get_by_test_id("viewer-hidden")).to_be_visible()
