"""An xy gantry rig on the dashboard (issue 21), with the real server and its Zenoh bridge on
loopback and headless Chromium, at 1280 and 768 px. With a rig that publishes an xy status
and latest state (tests/xyrig.py): the new-session page draws the gantry's rectangle, its
rails, beam and carriage (no arm, no ring) and checks the path against the rectangle as the
server does; the live page's 3D view shows the gantry. With the runtime driving a simulated
gantry: a session started from the page runs and its live page shows the gantry with the
hand moving. Screenshots in /work/scratch/xyweb/."""

from __future__ import annotations

import io
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image
from playwright.sync_api import Locator, Page, expect
from pydantic import SecretStr

from controller.runtime.node import RigNode, default_law, default_limits, simulated_xy_rig
from controller.sim.gantry import GANTRY_WORKSPACE
from server.settings import Settings
from server.viewer.router import live_view
from server.viewer.scene import RigScene
from tests.runtime.conftest import free_port
from tests.server.conftest import PASSWORD, SECRET
from tests.web.conftest import Stack, _prepare, served, sign_in, wait_until
from tests.web.test_viewer_note import SLOW
from tests.web.widths import WIDTHS
from tests.xyrig import FakeXYRig, stored_session

SHOTS = Path("/work/scratch/xyweb")


@pytest.fixture
def xy(database_url: str, dashboard: Path) -> Iterator[tuple[Stack, FakeXYRig]]:
    """The server with its bridge connected to the fake xy rig ``rig-xy``."""
    _prepare(database_url)
    with FakeXYRig() as rig, _served(database_url, rig.endpoint) as stack:
        yield stack, rig


@contextmanager
def _served(database_url: str, endpoint: str, node: RigNode | None = None) -> Iterator[Stack]:
    """The server (bridge connected to ``endpoint``, the dashboard) on a loopback port."""
    settings = Settings(
        database_url=database_url, secret_key=SecretStr(SECRET), zenoh_connect=[endpoint]
    )
    with served(settings, node) as stack:
        yield stack


@contextmanager
def _client(stack: Stack) -> Iterator[httpx.Client]:
    """An API client signed in as tina (therapist)."""
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _patient_and_rig(stack: Stack, code: str) -> tuple[int, dict[str, Any]]:
    """A new patient's id, once the xy rig is listed online, and the rig's geometry."""
    with _client(stack) as client:
        rigs = wait_until(lambda: [r for r in client.get("/api/rigs").json() if r["online"]], 30.0)
        stage = client.get("/api/stages").json()[0]["id"]
        body = {"code": code, "name": "Xena Gantry", "stage_id": stage, "a_h": 0.03}
        r = client.post("/api/patients", json=body)
        assert r.status_code == 201, r.text
        return int(r.json()["id"]), rigs[0]["geometry"]


def _shot(page: Page, name: str, full: bool = True) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    if full:
        page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=full, timeout=60_000)


def _drawn(slot: Locator, path: Path, timeout: float = 90.0) -> None:
    """A screenshot of the 3D view once viser's canvas has faded in (software WebGL on a
    loaded machine takes seconds): the gantry's dark carriage is then drawn."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    end = time.monotonic() + timeout
    while True:
        png = slot.screenshot(path=str(path), timeout=60_000)
        rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
        if rgb.sum(axis=2).min() < 200:
            return
        assert time.monotonic() < end, "the 3D view never drew the gantry"
        time.sleep(1.0)


def _drawing_the_gantry(scene: RigScene) -> bool:
    return scene.kinematics == "xy" and scene.samples_shown > 10


def _carriage_moved(scene: RigScene, start: tuple[float, ...]) -> bool:
    """The carriage is more than 2 cm from ``start`` (m)."""
    return bool(np.hypot(*np.subtract(scene._carriage.position, start)[:2]) > 0.02)


def _cm(m: float) -> str:
    return f"{m * 100:.0f}".replace("-", "−")


def test_the_new_session_page_draws_the_gantry_and_checks_the_rectangle(
    xy: tuple[Stack, FakeXYRig], tab: Page
) -> None:
    stack, _ = xy
    pid, geometry = _patient_and_rig(stack, "XY-1")
    clear = geometry["margin_m"]
    green = (
        f"the green rectangle (x {_cm(-0.25 + clear)} to {_cm(0.25 - clear)} cm, "
        f"y {_cm(0.25 + clear)} to {_cm(0.65 - clear)} cm)"
    )
    sign_in(tab, stack.base, path=f"/sessions/new?patient={pid}")
    drawing = tab.get_by_test_id("exercise-drawing")
    start = tab.get_by_test_id("start")
    for width, size in WIDTHS:
        tab.set_viewport_size(size)
        expect(start).to_be_enabled(timeout=30_000)
        expect(tab.get_by_test_id("rig-picker")).to_contain_text("rig-xy")
        expect(drawing.locator("svg")).to_have_attribute("data-reach", "box")
        expect(drawing.get_by_test_id("reach-box")).to_have_count(1)
        expect(drawing.get_by_test_id("gantry-rail")).to_have_count(2)
        expect(drawing.get_by_test_id("gantry-beam")).to_have_count(1)
        expect(drawing.get_by_test_id("gantry-carriage")).to_have_count(1)
        expect(drawing.get_by_test_id("reach-usable")).to_have_count(1)
        expect(drawing.get_by_test_id("reach-ring")).to_have_count(0)  # no arm, no annulus
        expect(drawing.get_by_text("rig base")).to_have_count(0)
        legend = tab.get_by_test_id("workspace-legend")
        expect(legend).to_contain_text("gantry")
        expect(legend).to_contain_text("x -25 cm to 25 cm, y 25 cm to 65 cm")
        expect(legend).not_to_contain_text("links")
        # The drawn rectangle is the rig's, 50 by 40 cm, and most of the drawing.
        outer = drawing.get_by_test_id("reach-outer").bounding_box()
        svg = drawing.locator("svg").bounding_box()
        assert outer is not None and svg is not None
        assert outer["height"] > 0.5 * svg["height"], (outer, svg)  # the reach fills the drawing
        assert outer["height"] / outer["width"] == pytest.approx(0.40 / 0.50, rel=0.02)
        _shot(tab, f"xy-new-session-{width}")

        # A circle around x = 15 cm: inside the arm's ring, outside the gantry's rectangle.
        tab.get_by_label("Centre x (cm)").fill("15")
        blocked = tab.get_by_test_id("start-blocked")
        expect(blocked).to_contain_text("outside " + green)
        expect(drawing.get_by_role("alert")).to_contain_text("outside " + green)
        expect(start).to_be_disabled()
        _shot(tab, f"xy-new-session-outside-{width}")
        tab.get_by_label("Centre x (cm)").fill("0")
        expect(blocked).to_have_count(0)

    # What the page accepts, the server accepts (prepared, then cancelled) ...
    tab.get_by_test_id("prepare").click()
    expect(tab.get_by_test_id("created-session")).to_be_visible()
    tab.get_by_test_id("cancel-session").click()
    # ... and what it refuses, the server refuses too, in the same rectangle's words.
    with _client(stack) as client:
        wide = {"kind": "circle", "center": [0.15, 0.45], "size": [0.10, 0.10]}
        body = {"patient_id": pid, "rig_id": "rig-xy", "exercise": wide, "start": False}
        r = client.post("/api/sessions", json=body)
        assert r.status_code == 422 and "gantry's reach" in r.json()["detail"], r.text


def test_the_live_page_shows_the_gantry_in_the_3d_view(
    xy: tuple[Stack, FakeXYRig], tab: Page
) -> None:
    stack, rig = xy
    pid, _ = _patient_and_rig(stack, "XY-2")
    sid = stored_session(stack.app, pid)
    sign_in(tab, stack.base, path=f"/sessions/{sid}/live")
    for width, size in WIDTHS:
        tab.set_viewport_size(size)
        tab.reload()
        tab.get_by_test_id("viewer-toggle").click()
        slot = tab.locator(".viewer-slot")
        slot.scroll_into_view_if_needed()
        frame = tab.frame_locator("[data-testid=viewer-frame]")
        expect(frame.locator("canvas").first).to_be_attached(timeout=SLOW)
        expect(frame.get_by_text("rig-xy").first).to_be_visible(timeout=SLOW)
        scene: RigScene = wait_until(lambda: live_view(stack.app, "rig-xy"), 30.0).scene
        wait_until(partial(_drawing_the_gantry, scene))
        assert scene.gantry == rig.workspace and scene.arm is None
        _drawn(slot, SHOTS / f"xy-live-3d-{width}.png")
        _shot(tab, f"xy-live-{width}", full=False)
        tab.get_by_test_id("viewer-toggle").click()


@pytest.fixture
def sim_xy(database_url: str, tmp_path: Path, dashboard: Path) -> Iterator[Stack]:
    """The server with its bridge and the runtime driving a simulated gantry ``rig-xy``."""
    _prepare(database_url)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rig = simulated_xy_rig("tremor")
    node = RigNode(
        "rig-xy", rig, params=default_law(rig), listen=[endpoint], journal_dir=tmp_path / "j",
        limits=default_limits(rig, overrun_streak=100_000, watchdog_s=30.0),  # not real-time
    )  # fmt: skip
    with node, _served(database_url, endpoint, node) as stack:
        yield stack


def test_a_session_on_a_simulated_gantry_starts_from_the_page_and_is_watched(
    sim_xy: Stack, tab: Page
) -> None:
    pid, geometry = _patient_and_rig(sim_xy, "XY-3")
    box = geometry["workspace_m"]
    assert geometry["kinematics"] == "xy" and geometry["source"] == "rig"
    assert (box["x_lo_m"], box["x_hi_m"], box["y_lo_m"], box["y_hi_m"]) == GANTRY_WORKSPACE
    sign_in(tab, sim_xy.base, path=f"/sessions/new?patient={pid}")
    tab.set_viewport_size(WIDTHS[0][1])
    drawing = tab.get_by_test_id("exercise-drawing")
    expect(drawing.locator("svg")).to_have_attribute("data-reach", "box")
    expect(drawing.get_by_test_id("gantry-rail")).to_have_count(2)
    tab.get_by_test_id("start").click()
    tab.wait_for_url("**/sessions/*/live", timeout=30_000)
    expect(tab.get_by_test_id("rig-state")).to_have_text("running", timeout=30_000)
    sid = tab.url.split("/sessions/")[1].split("/")[0]
    try:
        for width, size in WIDTHS:
            tab.set_viewport_size(size)
            tab.get_by_test_id("viewer-toggle").click()
            slot = tab.locator(".viewer-slot")
            slot.scroll_into_view_if_needed()
            frame = tab.frame_locator("[data-testid=viewer-frame]")
            expect(frame.locator("canvas").first).to_be_attached(timeout=SLOW)
            view = wait_until(lambda: live_view(sim_xy.app, "rig-xy"), 30.0)
            wait_until(partial(_drawing_the_gantry, view.scene))
            assert view.scene.gantry == GANTRY_WORKSPACE and view.scene.arm is None
            # the carriage follows the simulated hand: two different places
            wait_until(partial(_carriage_moved, view.scene, tuple(view.scene._carriage.position)))
            _drawn(slot, SHOTS / f"xy-sim-live-3d-{width}.png")
            _shot(tab, f"xy-sim-live-{width}", full=False)
            tab.get_by_test_id("viewer-toggle").click()
    finally:
        with _client(sim_xy) as client:
            client.post(f"/api/sessions/{sid}/stop", json={"reason": "test done"})
