"""The 3D view in headless Chromium, through the server, with a simulated rig streaming over
real Zenoh: the tubes are drawn in their colours, the hand moves, an engineer may watch and
sees no patient name, and no request leaves the server's origin. Screenshots are written to
``build/screenshots/viewer/``."""

from __future__ import annotations

import colorsys
import io
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.viewer.router import live_view
from tests.browser import chromium, require_chromium
from tests.server.conftest import PASSWORD
from tests.viewer.stack import Stack, stack
from tests.waiting import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SHOTS = Path(__file__).resolve().parents[2] / "build" / "screenshots" / "viewer"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    require_chromium()  # skip (or fail) before starting anything
    with stack(tmp_path_factory.mktemp("viewer-browser")) as s:
        yield s


def _signed_in_page(browser: Any, s: Stack, username: str) -> tuple[Any, list[str]]:
    context = browser.new_context(base_url=s.url, viewport={"width": 800, "height": 560})
    requests: list[str] = []
    context.on("request", lambda r: requests.append(r.url))
    r = context.request.post("/api/auth/login", data={"username": username, "password": PASSWORD})
    assert r.ok, r.text()
    return context.new_page(), requests


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _hue_counts(img: np.ndarray) -> dict[str, int]:
    """Pixels per tube colour family (by hue, saturated enough not to be grey)."""
    flat = img.reshape(-1, 3).astype(float) / 255.0
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in flat[::3]])
    h, sat, val = hsv[:, 0] * 360.0, hsv[:, 1], hsv[:, 2]
    vivid = (sat > 0.30) & (val > 0.25)
    return {
        "H-DR": int(np.sum(vivid & (h > 110) & (h < 175)) * 3),
        "R-DR": int(np.sum(vivid & (h > 30) & (h < 58)) * 3),
        "S-SR": int(np.sum(vivid & ((h > 335) | (h < 12))) * 3),
    }


def _settled(page: Any, path: Path, timeout: float = 90.0) -> bytes:
    """A screenshot once viser's canvas has faded in (it starts veiled in white; software
    WebGL on a loaded machine takes seconds): the arm's dark joints are then drawn."""
    end = time.monotonic() + timeout
    while True:
        png: bytes = page.screenshot(path=str(path), timeout=120_000)
        if _pixels(png)[260:].sum(axis=2).min() < 200 or time.monotonic() > end:
            return png
        time.sleep(1.0)


def _start_session(s: Stack, code: str, name: str) -> str:
    with s.sign_in("tina") as client:
        return s.start_session(client, code, name)


def _stop_session(s: Stack, session: str) -> None:
    with s.sign_in("tina") as client:
        client.post(f"/api/sessions/{session}/stop", json={"reason": "test over"})


def test_the_view_shows_the_tubes_and_the_moving_hand(live: Stack) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    session = _start_session(live, "P-V00", "Alan Turing")
    try:
        _look(live)
    finally:
        _stop_session(live, session)


def _look(live: Stack) -> None:
    with chromium() as browser:
        page, requests = _signed_in_page(browser, live, "tina")
        page.goto("/viewer/rig-v/")
        page.wait_for_selector("canvas", state="attached", timeout=120_000)
        view = wait_for(lambda: live_view(live.app, "rig-v"))
        wait_for(lambda: view.scene.samples_shown > 20 and view.scene.tube_builds >= 2, 30.0)
        first = _settled(page, SHOTS / "live-1.png")
        time.sleep(1.5)
        second = page.screenshot(path=str(SHOTS / "live-2.png"), timeout=120_000)
        a, b = _pixels(first), _pixels(second)
        counts = _hue_counts(a)
        for name, n in counts.items():
            assert n > 300, f"too few {name} pixels in the screenshot: {counts}"
        changed = np.any(np.abs(a.astype(int) - b.astype(int)) > 40, axis=2)
        changed[:260, 460:] = False  # the panel's numbers change too: only the scene counts
        changed[:160, :320] = False  # the browser's software-rendering notice
        assert changed.sum() > 30, "the hand did not move between the two screenshots"
        origin = live.url
        foreign = [u for u in requests if not u.startswith((origin, "data:", "blob:"))]
        assert not foreign, f"requests left the origin: {foreign}"
        page.context.close()


def test_an_engineer_may_watch_and_sees_no_patient_name(live: Stack) -> None:
    session = _start_session(live, "P-V01", "Grace Hopper")
    try:
        with chromium() as browser:
            page, requests = _signed_in_page(browser, live, "eddie")
            page.goto("/viewer/rig-v/")
            page.wait_for_selector("canvas", state="attached", timeout=120_000)
            page.wait_for_function(
                "sid => document.body.innerText.includes(sid)", arg=session, timeout=30_000
            )
            text = page.inner_text("body")
            assert "Rig" in text and "Region" in text and " cm" in text and " N" in text
            assert "Grace" not in text and "Hopper" not in text
            _settled(page, SHOTS / "engineer.png")
            foreign = [u for u in requests if not u.startswith((live.url, "data:", "blob:"))]
            assert not foreign, f"requests left the origin: {foreign}"
            page.context.close()
    finally:
        _stop_session(live, session)


def test_anonymous_browser_signs_in_and_comes_back_to_the_view(live: Stack) -> None:
    """A 3D-view link opened signed out (a bookmark, an expired sign-in) shows the
    dashboard's sign-in, which names the page and returns to it: the view, not raw JSON."""
    with chromium() as browser:
        context = browser.new_context(base_url=live.url)
        page = context.new_page()
        problems: list[str] = []
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        response = page.goto("/viewer/rig-v/")
        assert response is not None and response.status == 200
        assert "/signin?next=" in page.url
        notice = page.get_by_test_id("signin-notice")
        notice.wait_for(timeout=30_000)
        assert "Please sign in to open the 3D view of rig-v." in notice.inner_text()
        page.fill("input[name=username]", "tina")
        page.fill("input[name=password]", PASSWORD)
        page.click("button[type=submit]")
        page.wait_for_url("**/viewer/rig-v/", timeout=30_000)
        page.wait_for_selector("canvas", state="attached", timeout=120_000)
        view = wait_for(lambda: live_view(live.app, "rig-v"))
        wait_for(lambda: view.scene.samples_shown > 5, 30.0)
        _settled(page, SHOTS / "after-sign-in.png")
        assert not [p for p in problems if "Content Security Policy" in p], problems
        context.close()
