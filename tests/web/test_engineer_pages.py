"""Engineer pages (issue 23): a rig's "Recent stops and faults" lists its watchdog faults
(those /metrics counts), also one outside any session, which the list made from sessions
left out; the rigs table never says "p99 jitter 0 µs" for a running rig whose loop has not
measured yet; at 1280 and 768 px."""

from __future__ import annotations

from fastapi import FastAPI
from playwright.sync_api import Page, expect

from controller.protocol.messages import LoopStats
from server.db import utcnow
from server.rigs.models import Rig
from tests.server.test_dashboard_api import _rig_events
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot


def _unmeasured_status(app: FastAPI, rig: str) -> None:
    """The rig's row as the bridge stores a status (server.bridge.service, ``_on_status``)
    that a running rig sends before its loop has timed two ticks: its timings are zeros.
    The stack has no bridge, so the rigs API serves this row as it is."""
    loop = LoopStats(
        rate_hz=1000.0, ticks=1, period_mean_us=0.0, jitter_p50_us=0.0, jitter_p99_us=0.0,
        jitter_max_us=0.0, overruns=0, queue_depth=0, dropped_samples=0, frames_sent=0,
        frames_held=0, malformed_messages=0,
    )  # fmt: skip
    with app.state.db.writer() as db:
        row = db.get(Rig, rig) or Rig(id=rig)
        row.last_seen, row.online, row.state = utcnow(), True, "running"
        row.health = loop.model_dump() | {"seq": 1, "stop_reason": ""}
        db.add(row)
        db.commit()


def test_recent_stops_list_every_fault_and_no_zero_jitter_is_shown(stack: Stack, tab: Page) -> None:
    app: FastAPI = stack.app
    _rig_events(app, "rig-t", [(None, "fault", "loop watchdog expired: torque off")])
    _unmeasured_status(app, "rig-t")
    sign_in(tab, stack.base, username="erin", path="/engineering")
    for width in each_width(tab):
        cell = tab.get_by_test_id("rig-loop-rig-t")
        expect(cell).to_have_text("0 overruns, jitter not measured yet")
        screenshot(tab, f"engineering-rigs-{width}")
    tab.goto(stack.url("/engineering/rigs/rig-t"))
    for width in each_width(tab):
        stops = tab.get_by_test_id("rig-stops")
        expect(stops).to_contain_text(
            "fault: loop watchdog expired: torque off (no session running)"
        )
        facts = tab.locator("dl.facts")
        expect(facts).to_contain_text("not measured yet")
        assert "0.0" not in facts.inner_text()
        screenshot(tab, f"engineering-rig-page-{width}")
