"""The patient page (issue 23): the stage's stored meaning beside the stage; at 1280 and
768 px."""

from __future__ import annotations

from pathlib import Path

from playwright.sync_api import Page, ViewportSize, expect

from tests.server.insight_sessions import add_patient
from tests.web.conftest import Stack, sign_in

WIDTHS: tuple[tuple[str, ViewportSize], ...] = (
    ("1280", {"width": 1280, "height": 800}),
    ("768", {"width": 768, "height": 1024}),
)
SHOTS = Path("/work/scratch/shots")


def test_the_stage_is_shown_with_its_meaning(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="S-1")  # stage S3
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    for width, size in WIDTHS:
        tab.set_viewport_size(size)
        tab.reload()
        stage = tab.get_by_test_id("stage")
        expect(stage).to_have_text("S3 — Guided: 2 cm of free motion around the path.")
        fits = stage.evaluate("(e) => e.scrollWidth <= e.clientWidth")
        assert fits
        tab.screenshot(path=str(SHOTS / f"patient-stage-{width}.png"))
