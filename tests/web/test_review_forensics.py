"""The review page's stop forensics (issue 23): each stop's three small charts (distance,
speed, force) are drawn whole inside their cards, the force chart shows the patient's line,
and the legends are not cut; at 1280 and 768 px."""

from __future__ import annotations

from playwright.sync_api import Page, expect

from tests.server.insight_sessions import EDGE_RIDER, SPIKER, add_patient, store_session
from tests.web.conftest import Stack, shot, sign_in
from tests.web.widths import each_width, screenshot

#: For each stop chart: its figure's and canvas's boxes, each legend entry's overflow, and
#: how many pixels of the first series' colour the canvas holds.
_LAYOUT = """(rgb) => [...document.querySelectorAll('[data-testid=stop-records] figure.chart')]
  .map((fig) => {
    const canvas = fig.querySelector('canvas');
    const f = fig.getBoundingClientRect(), c = canvas.getBoundingClientRect();
    const ctx = canvas.getContext('2d');
    const p = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
    let line = 0;
    for (let i = 0; i < p.length; i += 4)
      if (Math.abs(p[i] - rgb[0]) + Math.abs(p[i + 1] - rgb[1]) + Math.abs(p[i + 2] - rgb[2]) < 30
          && p[i + 3] > 200) line++;
    const labels = [...fig.querySelectorAll('.u-legend .u-label')].map((l) => {
      const r = l.getBoundingClientRect();
      return { text: l.textContent, cut: l.scrollWidth > l.clientWidth + 1
        || r.right > f.right + 1 || r.left < f.left - 1 };
    });
    return { id: fig.dataset.testid, fig: [f.left, f.right], canvas: [c.left, c.right],
             width: f.width, line, labels };
  })"""


def _review(tab: Page, stack: Stack, sid: str) -> None:
    """The review page of session ``sid``, loaded."""
    tab.goto(stack.url(f"/sessions/{sid}"))
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()


def test_the_stop_charts_are_drawn_whole_and_readable(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="F-1")
    sid = store_session(stack.app.state.db, pid, SPIKER, duration=8.0, t0=100.0)
    sign_in(tab, stack.base)
    for width in each_width(tab, reload=False):
        _review(tab, stack, sid)
        records = tab.get_by_test_id("stop-records")
        expect(records.locator("canvas")).to_have_count(3)
        records.scroll_into_view_if_needed()
        shot(tab, f"23-stop-forensics-{width}")
        screenshot(tab, f"stop-forensics-{width}")
        # The patient's force (navy), in the force chart; speed (amber), distance (grey).
        colours = {"distance": (31, 41, 55), "speed": (224, 161, 0), "force": (31, 58, 147)}
        for kind, rgb in colours.items():
            [chart] = [c for c in tab.evaluate(_LAYOUT, list(rgb)) if c["id"].endswith(f"-{kind}")]
            # Wide enough to read (not ~130 px), the canvas inside its card.
            assert chart["width"] >= 260, (width, chart)
            assert chart["canvas"][0] >= chart["fig"][0] - 1, (width, chart)
            assert chart["canvas"][1] <= chart["fig"][1] + 1, (width, chart)
            assert chart["line"] > 40, (width, kind, chart)
            assert chart["labels"] and not any(lab["cut"] for lab in chart["labels"]), (
                width,
                chart,
            )


def test_the_what_if_tells_an_emergency_stop_from_a_safety_stop(stack: Stack, tab: Page) -> None:
    """The therapist's own emergency stop is not a "safety stop, recorded yes, predicted no"
    (which read as if another band would have avoided it): the table says who stopped it;
    and the table is styled as the page's other tables (header shaded, rows ruled)."""
    pid = add_patient(stack.app.state.db, code="F-2")
    sid = store_session(stack.app.state.db, pid, EDGE_RIDER, a_h=0.02, duration=10.0, estop_at=6.0)
    sign_in(tab, stack.base)
    for width in each_width(tab, reload=False):
        _review(tab, stack, sid)
        tab.get_by_test_id("what-if-a-h").fill("3")
        tab.get_by_test_id("what-if-run").click()
        table = tab.get_by_test_id("what-if-table")
        expect(table).to_be_visible(timeout=120_000)
        safety = table.locator("tr", has_text="safety stop")
        expect(safety.locator("td").first).to_have_text("no")
        estop = table.locator("tr", has_text="emergency stop pressed by a person")
        expect(estop.locator("td").first).to_contain_text("yes, at 6.0 s")
        expect(estop.locator("td").nth(1)).to_contain_text("not predicted")
        expect(tab.get_by_test_id("what-if-estop")).to_contain_text(
            "no free band, wider or narrower, would have avoided it"
        )
        style = table.evaluate(
            """(t) => { const h = getComputedStyle(t.querySelector('thead th'));
                const d = getComputedStyle(t.querySelector('tbody td'));
                return [h.backgroundColor, d.paddingLeft, d.borderBottomStyle]; }"""
        )
        assert style[0] not in ("rgba(0, 0, 0, 0)", "transparent"), style
        assert float(style[1].removesuffix("px")) >= 6 and style[2] == "solid", style
        tab.get_by_test_id("what-if").scroll_into_view_if_needed()
        screenshot(tab, f"what-if-estop-{width}")


def test_the_dashboard_speaks_the_glossary(stack: Stack, tab: Page) -> None:
    """The patient page's radii and the review's metrics and stop sentence use the server's
    glossary (server/glossary.py, the PDF's words): a_i is where the robot pulls back hardest;
    the emergency stop's braking is the speed the rig reported, the same in the event and in
    the sentence (it said 0.011 m/s in one and the speed 1 s later in the other)."""
    from server import glossary
    from tests.server.insight_sessions import ESTOP_BRAKED_M_S

    pid = add_patient(stack.app.state.db, code="F-3")
    sid = store_session(stack.app.state.db, pid, EDGE_RIDER, duration=8.0, estop_at=5.0)
    sign_in(tab, stack.base)
    for width in each_width(tab, reload=False):
        tab.goto(stack.url(f"/patients/{pid}"))
        radius = tab.get_by_test_id("radii").locator("div", has=tab.get_by_test_id("radius-a_i"))
        expect(radius.locator("dd.muted")).to_have_text(glossary.RADII["a_i"])
        screenshot(tab, f"glossary-patient-{width}")
        _review(tab, stack, sid)
        figure = f"{ESTOP_BRAKED_M_S:.3f} m/s"
        expect(tab.get_by_test_id("stops")).to_contain_text(f"braked to {figure}")
        expect(tab.get_by_test_id("stop-explanation")).to_have_text(
            f"Emergency stop pressed; the robot braked the hand to {figure} "
            "and removed motor power."
        )
        label, meaning = glossary.METRICS["safety_stops"]
        metric = tab.get_by_test_id("metrics").locator(".metric", has_text=label)
        expect(metric.locator(".meaning")).to_have_text(meaning)
        tab.get_by_test_id("stop-records").scroll_into_view_if_needed()
        screenshot(tab, f"glossary-review-{width}")
