"""The session review after a live a_h change: the distance chart shades the bands as steps of
session time (a_h 2 cm before the change, 3 cm after, read from the canvas's pixels), the
change is marked and listed once, a config_applied event that changed nothing is not counted,
and an aborted session with no change says so; at desktop and tablet widths."""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import Page, ViewportSize, expect

from tests.server.conftest import PASSWORD
from tests.server.insight_sessions import add_chunks
from tests.web.conftest import Stack, shot, sign_in, watch_origin

DESKTOP: ViewportSize = {"width": 1280, "height": 900}
TABLET: ViewportSize = {"width": 768, "height": 1024}
#: Each segment of the stored session, s; the live change is at the end of the first.
SEGMENT_S = 20.0
#: When the config_applied event that changed nothing comes, s from the first sample (off
#: the chart's 2 s grid lines, so that a mark drawn there could not hide under one).
LATE_S = 30.7
#: When the second live change of a ``back`` session brings a_h back, s from the first sample.
BACK_S = 35.0
#: The bands' shape parameter a (1/m²) of the sessions, and after the live change of a.
A_BEFORE, A_AFTER = 3000.0, 1500.0


def _patient(stack: Stack, code: str) -> int:
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        stage = client.get("/api/stages").json()[0]["id"]
        r = client.post(
            "/api/patients", json={"code": code, "name": "Ada Lovelace", "stage_id": stage}
        )
        assert r.status_code == 201, r.text
        return int(r.json()["id"])


def _stored(
    stack: Stack,
    pid: int,
    *,
    change: bool,
    state: str = "completed",
    change_a: bool = False,
    back: bool = False,
) -> str:
    """A finalised session on rig-r: ``2 × SEGMENT_S`` of simulated telemetry, a_h 2.0 cm then
    (``change``) 3.0 cm from a live change at ``SEGMENT_S``; in both sessions a config_applied
    event of a request that changed none of their parameters at ``LATE_S``. ``change_a``:
    instead, a_h stays 2.0 cm and the live change halves ``a`` (A_BEFORE → A_AFTER), which
    widens R-DR (a_r 5.2 → 7.1 cm). ``back`` (with ``change``): a second live change at
    ``BACK_S`` brings a_h back to 2.0 cm, where the session began."""
    import numpy as np

    from controller.protocol import Exercise
    from server.db import utcnow
    from server.demo import simulated_samples
    from server.rigs.models import Rig
    from server.sessions.models import (
        SessionEvent,
        SessionParamChange,
        TherapySession,
    )
    from server.sessions.service import finalise_session

    first = simulated_samples("tremor", 0.02, SEGMENT_S, seed=3)
    second = simulated_samples(
        "tremor", 0.03 if change else 0.02, SEGMENT_S, seed=4, first_seq=int(first["seq"][-1]) + 1
    )
    dt = float(first["t"][1] - first["t"][0])
    second["t"] += float(first["t"][-1]) + dt
    samples = np.concatenate([first, second])
    samples["t"] += 100.0  # rig time does not start at 0: the page must subtract t0
    at_seq, at_t = int(second["seq"][0]), float(second["t"][0]) + 100.0
    end_a_h = 0.03 if change and not back else 0.02
    end = {"a_h": 0.02, "a": A_AFTER} if change_a else {"a_h": end_a_h, "a": A_BEFORE}
    late = int(np.searchsorted(samples["t"] - samples["t"][0], LATE_S))
    sid = str(uuid.uuid4())
    with stack.app.state.db.writer() as db:
        if db.get(Rig, "rig-r") is None:
            db.add(Rig(id="rig-r"))
        now = utcnow()
        db.add(
            TherapySession(
                id=sid, patient_id=pid, rig_id="rig-r", exercise=Exercise().model_dump(),
                params=end, state=state, reason="test", created_at=now,
                started_at=now, ended_at=now, first_seq=0, last_seq=int(samples["seq"][-1]),
                created_by="tina",
            )
        )  # fmt: skip
        db.flush()
        add_chunks(db, sid, samples)
        applied: list[tuple[int, float, dict[str, Any]]] = [
            (int(samples["seq"][late]), float(samples["t"][late]), end)
        ]
        if change_a:
            applied.insert(0, (at_seq, at_t, end))
            db.add(
                SessionParamChange(
                    session_id=sid, seq=at_seq, t=at_t, a_h=0.02,
                    params={"before": {"a": A_BEFORE}, "after": {"a": A_AFTER}},
                    user="tina", reason="softer restoring band",
                )
            )  # fmt: skip
        elif change:
            applied.insert(0, (at_seq, at_t, {"a_h": 0.03}))
            db.add(
                SessionParamChange(
                    session_id=sid, seq=at_seq, t=at_t, a_h=0.03,
                    params={"before": {"a_h": 0.02}, "after": {"a_h": 0.03}},
                    user="tina", reason="moving well",
                )
            )  # fmt: skip
            if back:
                i = int(np.searchsorted(samples["t"] - samples["t"][0], BACK_S))
                db.add(
                    SessionParamChange(
                        session_id=sid, seq=int(samples["seq"][i]), t=float(samples["t"][i]),
                        a_h=0.02, params={"before": {"a_h": 0.03}, "after": {"a_h": 0.02}},
                        user="tina", reason="tired again",
                    )
                )  # fmt: skip
        for seq, t, params in applied:
            db.add(
                SessionEvent(
                    session_id=sid, rig_id="rig-r", kind="config_applied", seq=seq, t=t,
                    detail=f"request {uuid.uuid4()}: applied", snapshot={"params": params},
                )
            )  # fmt: skip
        db.flush()
        finalise_session(db, sid)
        db.commit()
    return sid


#: Reads, in the distance chart's canvas, the H-DR band's height (pixels) in columns around
#: fractions of the plot's width, and whether a mark's navy dashed line crosses a column.
_READ_CANVAS = """([fractions, hdr, rdr, mark]) => {
  const fig = document.querySelector('[data-testid=review-distance]');
  const canvas = fig.querySelector('canvas');
  const over = fig.querySelector('.u-over').getBoundingClientRect();
  const box = canvas.getBoundingClientRect();
  const k = canvas.width / box.width;
  const ctx = canvas.getContext('2d');
  const near = (p, i, c) =>
    Math.abs(p[i] - c[0]) + Math.abs(p[i + 1] - c[1]) + Math.abs(p[i + 2] - c[2]) < 18;
  const top = Math.round((over.top - box.top) * k), h = Math.round(over.height * k);
  const column = (x) => {
    const p = ctx.getImageData(x, top, 1, h).data;
    let first = -1, last = -1, amber = 0, navy = 0;
    for (let y = 0; y < h; y++) {
      if (near(p, 4 * y, hdr)) { if (first < 0) first = y; last = y; }
      if (near(p, 4 * y, rdr)) amber++;
      if (near(p, 4 * y, mark)) navy++;
    }
    return { green: first < 0 ? 0 : last - first + 1, amber, navy };
  };
  const left = Math.round((over.left - box.left) * k), w = Math.round(over.width * k);
  return fractions.map((f) => {
    const cols = [];
    for (let dx = -6; dx <= 6; dx++) cols.push(column(left + Math.round(f * w) + dx));
    const med = (key) => cols.map((c) => c[key]).sort((a, b) => a - b)[cols.length >> 1];
    return { green: med('green'), amber: med('amber'), navy: Math.max(...cols.map((c) => c.navy)) };
  });
}"""
#: The colours of REGION_BANDS (web/src/regions.ts; the canvas is transparent, so its pixels
#: keep them, with their alpha) and of the marks (#1f3a93).
HDR, RDR, NAVY = (46, 157, 91), (224, 161, 0), (31, 58, 147)


def _drawn(page: Page) -> None:
    """Wait until the distance chart's plot area has been painted (its bands are drawn)."""
    page.get_by_test_id("review-distance").scroll_into_view_if_needed()
    page.wait_for_function(
        """() => {
  const fig = document.querySelector('[data-testid=review-distance]');
  const canvas = fig && fig.querySelector('canvas');
  const over = fig && fig.querySelector('.u-over');
  if (!canvas || !over || !canvas.width) return false;
  const a = over.getBoundingClientRect(), b = canvas.getBoundingClientRect();
  const k = canvas.width / b.width;
  const x = Math.round((a.left - b.left + a.width / 4) * k);
  const y = Math.round((a.bottom - b.top - 3) * k);
  return canvas.getContext('2d').getImageData(x, y, 1, 1).data[3] > 0;
}"""
    )


def _columns(page: Page, fractions: list[float]) -> list[dict[str, int]]:
    result: list[dict[str, int]] = page.evaluate(_READ_CANVAS, [fractions, HDR, RDR, NAVY])
    return result


def test_bands_step_at_a_live_change_and_only_real_changes_count(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    pid = _patient(stack, "R-1")
    sid = _stored(stack, pid, change=True)
    aborted = _stored(stack, pid, change=False, state="aborted")
    sign_in(tab, stack.base)
    for size, name in (
        (DESKTOP, "20-review-live-change-1280"),
        (TABLET, "20-review-live-change-768"),
    ):
        tab.set_viewport_size(size)
        tab.goto(stack.url(f"/sessions/{sid}"))
        expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
        _drawn(tab)
        shot(tab, name)
        # Before the change (a quarter of the way) H-DR ends at 2 cm, after it at 3 cm: the
        # green band is 1.5 times as tall; the old page shaded 3 cm everywhere (ratio 1).
        span = 2 * SEGMENT_S
        early, mark, late, end = _columns(tab, [0.25, 0.5, LATE_S / span, 0.97])
        assert early["green"] > 10 and late["green"] > 10, (early, late)
        assert abs(late["green"] / early["green"] - 1.5) < 0.12, (early, late)
        assert abs(end["green"] - late["green"]) <= 2, (late, end)
        assert early["amber"] > 0 and late["amber"] > 0
        assert mark["navy"] > 20, mark
        assert max(early["navy"], late["navy"], end["navy"]) < 5, (early, late, end)
        # One change, listed with its time from the first sample; the later config_applied
        # event that changed nothing is neither counted nor listed.
        changes = tab.get_by_test_id("param-changes")
        expect(changes).to_contain_text("1 live parameter change,")
        expect(tab.get_by_test_id("param-change")).to_have_count(1)
        expect(tab.get_by_test_id("param-change")).to_contain_text("a_h 2.0 cm → 3.0 cm by tina")
        at = float(tab.get_by_test_id("param-change").inner_text().split()[1])
        assert abs(at - SEGMENT_S) < 0.1
        expect(tab.get_by_test_id("path-legend")).to_contain_text("Navy line")
        expect(tab.get_by_test_id("path-legend")).to_contain_text(
            "at the end of the session (a_h 3.0 cm; 2.0 cm at the start)"
        )
        expect(tab.get_by_test_id("what-if")).to_contain_text(
            "This session's a_h changed live: 2.0 cm at the start, 3.0 cm at the end"
        )
    # The aborted session's only config_applied event changed nothing: no change, no mark, and
    # one band height over its whole time.
    tab.goto(stack.url(f"/sessions/{aborted}"))
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    _drawn(tab)
    columns = _columns(tab, [0.25, 0.5, LATE_S / (2 * SEGMENT_S)])
    assert max(c["green"] for c in columns) - min(c["green"] for c in columns) <= 2, columns
    assert all(c["navy"] < 5 for c in columns), columns
    expect(tab.get_by_test_id("param-changes")).to_have_text(
        "No live parameter change in this session."
    )
    expect(tab.get_by_test_id("path-legend")).to_contain_text("(a_h 2.0 cm)")
    shot(tab, "20-review-aborted-no-change-768")
    assert offsite == []


def test_a_live_change_of_the_band_shape_steps_the_bands_exactly(stack: Stack, tab: Page) -> None:
    """A live change of ``a`` (a_h unchanged) widens R-DR: the page shades the bands before
    the change too (it used to leave them blank, unable to derive them from a_h), with the
    radii the server computed from the full parameters on each side of the change."""
    pid = _patient(stack, "R-2")
    sid = _stored(stack, pid, change=False, change_a=True)
    sign_in(tab, stack.base)
    tab.set_viewport_size(DESKTOP)
    tab.goto(stack.url(f"/sessions/{sid}"))
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    _drawn(tab)
    shot(tab, "21-review-live-change-of-a-1280")
    # Shaded on both sides of the change (the chart's scale shows the H-DR band whole and
    # the start of R-DR, whose outer edge lies beyond the distances recorded).
    early, late = _columns(tab, [0.25, LATE_S / (2 * SEGMENT_S)])
    assert early["green"] > 10 and abs(early["green"] - late["green"]) <= 2, (early, late)
    assert early["amber"] > 0 and late["amber"] > 0, (early, late)
    expect(tab.get_by_test_id("param-change")).to_contain_text("a 3000 → 1500")
    # 40 000 samples of about 170 bytes: the export says what it will weigh.
    expect(tab.get_by_test_id("csv")).to_have_text("Export CSV (every sample, about 6.8 MB)")
    # ... beside the spreadsheet's 50 Hz file (a twentieth), Parquet and the FHIR record.
    exports = tab.get_by_test_id("exports")
    expect(exports.get_by_test_id("csv-50hz")).to_have_text(
        "Spreadsheet (CSV, 50 rows a second, about 340 kB)"
    )
    for testid, path in (("parquet", "/export.parquet"), ("fhir", "/fhir")):
        assert (exports.get_by_test_id(testid).get_attribute("href") or "").endswith(path)
    with tab.expect_download() as download:
        exports.get_by_test_id("csv-50hz").click()
    rows = Path(download.value.path()).read_text().splitlines()
    assert rows[0].startswith("seq,t_s,x_0_m,x_1_m") and len(rows) == 40_000 // 20 + 1
    # How far the bands moved, from the server's radii: R-DR reaches 5.2 cm, then 7.1 cm.
    expect(tab.get_by_test_id("param-change-bands")).to_have_text(
        " — bands: a_r 5.2 → 7.1 cm, a_t 6.2 → 8.1 cm"
    )
    expect(tab.get_by_test_id("review")).not_to_contain_text("The bands are not shaded")


def test_the_charts_follow_the_window_when_it_narrows(stack: Stack, tab: Page) -> None:
    """A tablet turned from landscape to portrait: the review's charts shrink with the window
    (no sideways scrolling, no chart wider than the page) and grow back."""
    pid = _patient(stack, "R-3")
    sid = _stored(stack, pid, change=True)
    sign_in(tab, stack.base)
    tab.set_viewport_size(DESKTOP)
    tab.goto(stack.url(f"/sessions/{sid}"))
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    _drawn(tab)
    widest = (
        "() => Math.max(...[...document.querySelectorAll('canvas')]"
        ".map((c) => c.getBoundingClientRect().right))"
    )
    assert tab.evaluate(widest) > TABLET["width"]
    tab.set_viewport_size(TABLET)
    narrow = TABLET["width"]
    tab.wait_for_function(
        f"() => ({widest})() <= {narrow} && document.documentElement.scrollWidth <= {narrow}"
    )
    shot(tab, "22-review-turned-to-portrait-768")
    tab.set_viewport_size(DESKTOP)
    tab.wait_for_function(f"() => ({widest})() > {TABLET['width'] + 100}")


def test_the_what_if_names_live_changes_that_came_back_to_the_start(
    stack: Stack, tab: Page
) -> None:
    """a_h 2 → 3 → 2 cm: the session did not run at 2 cm "throughout" (the audit saw that)."""
    pid = _patient(stack, "R-4")
    sid = _stored(stack, pid, change=True, back=True)
    sign_in(tab, stack.base)
    tab.goto(stack.url(f"/sessions/{sid}"))
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    expect(tab.get_by_test_id("param-change")).to_have_count(2)
    card = tab.get_by_test_id("what-if")
    expect(card).to_contain_text("This session's a_h changed live: 2.0 cm at the start, 2.0 cm")
    expect(card).not_to_contain_text("throughout")
