"""The patient page (issue 23): the stage's stored meaning beside the stage; at 1280 and
768 px."""

from __future__ import annotations

from playwright.sync_api import Page, expect

from tests.server.insight_sessions import add_patient
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot


def test_the_stage_is_shown_with_its_meaning(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="S-1")  # stage S3
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    for width in each_width(tab):
        stage = tab.get_by_test_id("stage")
        expect(stage).to_have_text("S3 — Guided: 2 cm of free motion around the path.")
        fits = stage.evaluate("(e) => e.scrollWidth <= e.clientWidth")
        assert fits
        screenshot(tab, f"patient-stage-{width}", full=False)


#: Where each a_h (cm) sits on the slider's track, as a share of the track's width: the
#: common 0-5 cm take three quarters of it (the linear 0-30 cm gave them a sixth).
_AT = "(s) => Number(s.value) / Number(s.max)"


def test_the_a_h_slider_gives_the_common_range_most_of_its_track(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="S-2")
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    slider, number = tab.get_by_test_id("ah-slider"), tab.get_by_test_id("ah-number")
    for width in each_width(tab):
        number.fill("5")
        expect(slider).to_have_attribute("aria-valuetext", "5.0 centimetres")
        assert slider.evaluate(_AT) >= 0.7
        number.fill("1")
        assert 0.1 <= slider.evaluate(_AT) <= 0.2
        # The typed value still takes the whole range, and the slider's end is 30 cm.
        number.fill("30")
        assert slider.evaluate(_AT) == 1.0
        expect(tab.get_by_test_id("radius-a_h")).to_have_text("30.00 cm")
        # Dragging half way sets a value in the common range, to 0.1 cm.
        box = slider.bounding_box()
        assert box is not None
        tab.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        text = number.input_value()
        assert 2.5 <= float(text) <= 4.0 and len(text.split(".")[1]) == 1, text
        # Arrow keys: 0.1 cm a press wherever the thumb is; Page Up: 1 cm.
        number.fill("2.0")
        slider.focus()
        slider.press("ArrowRight")
        expect(number).to_have_value("2.1")
        slider.press("PageUp")
        expect(number).to_have_value("3.1")
        # The scale's labels: 5 cm three quarters of the way along, 30 cm at the end.
        labels = tab.get_by_test_id("ah-slider-scale").locator("span")
        five = labels.filter(has_text="5").first.bounding_box()
        assert five is not None
        assert (five["x"] + five["width"] / 2 - box["x"]) / box["width"] > 0.7
        tab.get_by_test_id("ah-slider").scroll_into_view_if_needed()
        screenshot(tab, f"patient-ah-slider-{width}", full=False)
