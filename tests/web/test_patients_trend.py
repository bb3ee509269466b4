"""The patients list's "Trend (time free)" counts the sessions the a_h recommendation counts
(issue 23): a minute's sessions recorded at 1 kHz (59.999 s) count in both (the list left
them out and read "—" for a patient with five of them); a 30 s one counts in neither."""

from __future__ import annotations

from fastapi import FastAPI
from playwright.sync_api import Page, expect

from tests.server.insight_sessions import add_patient
from tests.server.test_dashboard_api import GOOD, add_finished_sessions
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot


def _minute(hdr: float, duration: float = 59.999) -> dict[str, object]:
    return {**GOOD, "time_fraction": {"H-DR": hdr, "R-DR": 1 - hdr}, "duration_s": duration}


def test_the_trend_counts_what_the_recommendation_counts(stack: Stack, tab: Page) -> None:
    app: FastAPI = stack.app
    pid = add_patient(app.state.db, code="T-1")
    # Five minutes' sessions, H-DR 60 % for the three before the last, 90 % in the last; and
    # a 30 s session after them that counts nowhere (it would make the trend -30 pts).
    add_finished_sessions(
        app, pid, [_minute(0.5), _minute(0.6), _minute(0.6), _minute(0.6), _minute(0.9)]
    )
    add_finished_sessions(app, pid, [_minute(0.3, duration=30.0)])
    sign_in(tab, stack.base, path="/patients")
    for width in each_width(tab):
        row = tab.get_by_test_id("patient-table").locator("tr", has_text="T-1")
        expect(row).to_contain_text("▲ +30 pts")
        expect(row).to_contain_text("more time free")
        screenshot(tab, f"patients-trend-{width}")
    # The recommendation panel counts the same five.
    tab.goto(stack.url(f"/patients/{pid}"))
    expect(tab.get_by_test_id("recommendation")).not_to_contain_text("not enough sessions")
