"""The downloads together (issue 23): on the review page and on the patient page, one row
holds the session's PDF report, its spreadsheet and full-rate exports and the patient's FHIR
record (the FHIR export had no button); the FHIR button downloads a named JSON Bundle; the row
fits the page at 1280 and 768 px."""

from __future__ import annotations

import json
from pathlib import Path

from playwright.sync_api import Page, expect

from tests.server.insight_sessions import EDGE_RIDER, add_patient, store_session
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot

ALL = ("report-pdf", "csv-50hz", "csv", "parquet", "fhir")


def _row_fits(page: Page) -> None:
    exports = page.get_by_test_id("exports")
    for testid in ALL:
        expect(exports.get_by_test_id(testid)).to_be_visible()
    inside = exports.evaluate(
        """(row) => [...row.querySelectorAll('a')].every((a) => {
             const r = a.getBoundingClientRect();
             return r.left >= 0 && r.right <= document.documentElement.clientWidth; })
           && document.documentElement.scrollWidth <= document.documentElement.clientWidth"""
    )
    assert inside


def test_the_pdf_data_and_fhir_exports_sit_together(stack: Stack, tab: Page) -> None:
    pid = add_patient(stack.app.state.db, code="X-1")
    sid = store_session(stack.app.state.db, pid, EDGE_RIDER, duration=4.0)
    sign_in(tab, stack.base)
    for width in each_width(tab, reload=False):
        tab.goto(stack.url(f"/sessions/{sid}"))
        expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
        _row_fits(tab)
        screenshot(tab, f"exports-review-{width}", full=False)
        tab.goto(stack.url(f"/patients/{pid}"))
        exports = tab.get_by_test_id("exports")
        expect(exports).to_contain_text("latest session")
        href = exports.get_by_test_id("report-pdf").get_attribute("href") or ""
        assert href == f"/api/sessions/{sid}/report.pdf", href
        _row_fits(tab)
        exports.scroll_into_view_if_needed()
        screenshot(tab, f"exports-patient-{width}")
    with tab.expect_download() as download:
        tab.get_by_test_id("exports").get_by_test_id("fhir").click()
    assert download.value.suggested_filename == "patient-X-1-fhir.json"
    bundle = json.loads(Path(download.value.path()).read_text())
    assert bundle["resourceType"] == "Bundle"
    assert "Procedure" in {e["resource"]["resourceType"] for e in bundle["entry"]}
