"""The patient page's a_h control after a save and at 0.1 cm precision: once saved, the
control, the radii preview and the button show the value in force and Save stays off until
the value differs (a second Save cannot silently revert); an entry finer than 0.1 cm is
rounded half up, said so, and the previewed, labelled and sent values agree."""

from __future__ import annotations

from decimal import ROUND_HALF_UP, Decimal

import httpx
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from playwright.sync_api import Page, expect

from tests.web.conftest import Stack, shot, sign_in
from tests.web.test_dashboard import DESKTOP, TABLET, _api, _new_patient


def _a_h(client: httpx.Client, pid: int) -> float:
    """The patient's a_h in force on the server (m)."""
    return float(client.get(f"/api/patients/{pid}").json()["effective"]["radii"]["a_h"])


def _changes(client: httpx.Client, pid: int) -> int:
    """How many a_h changes the audit trail holds for the patient."""
    rows = client.get(
        "/api/audit", params={"entity": "patient", "entity_id": str(pid), "limit": 200}
    ).json()
    return sum(1 for a in rows if a["action"] == "parameter_changed")


def _save(page: Page, reason: str) -> None:
    page.get_by_test_id("ah-reason").fill(reason)
    page.get_by_test_id("ah-save").click()
    expect(page.get_by_test_id("patient-notice")).to_contain_text("Saved")


def test_after_a_save_the_control_shows_the_value_in_force(stack: Stack, tab: Page) -> None:
    with _api(stack) as client:
        pid = _new_patient(client, "AH-1", a_h=0.01)
        sign_in(tab, stack.base, path=f"/patients/{pid}")
        number, save = tab.get_by_test_id("ah-number"), tab.get_by_test_id("ah-save")
        expect(number).to_have_value("1.0")
        expect(save).to_be_disabled()
        expect(save).to_have_text("Save (a_h is already 1.0 cm)")

        number.fill("3")
        expect(save).to_have_text("Save a_h = 3.0 cm")
        _save(tab, "steadier in the last sessions")
        assert abs(_a_h(client, pid) - 0.03) < 1e-9
        # The control now holds the new value in force, not the old one.
        expect(tab.get_by_test_id("ah-in-force")).to_have_text("3.0 cm")
        expect(number).to_have_value("3.0")
        expect(tab.get_by_test_id("ah-slider")).to_have_attribute(
            "aria-valuetext", "3.0 centimetres"
        )
        expect(tab.get_by_test_id("radius-a_h")).to_have_text("3.00 cm")
        expect(save).to_be_disabled()
        expect(save).to_have_text("Save (a_h is already 3.0 cm)")
        expect(tab.get_by_role("button", name="Back to")).to_have_count(0)
        for size, name in (
            (DESKTOP, "40-patient-a_h-saved-1280"),
            (TABLET, "40-patient-a_h-saved-768"),
        ):
            tab.set_viewport_size(size)
            shot(tab, name)

        # A reason and Enter with nothing changed sends nothing: a_h stays 3.0 cm.
        tab.get_by_test_id("ah-reason").fill("again")
        tab.get_by_test_id("ah-reason").press("Enter")
        tab.wait_for_load_state("networkidle")
        assert abs(_a_h(client, pid) - 0.03) < 1e-9
        assert _changes(client, pid) == 1

        # A change made elsewhere (here, the API) reaches the control when the page reloads
        # the patient (a save of the profile, a recommendation): it follows the value in force.
        r = client.patch(f"/api/patients/{pid}", json={"a_h": 0.045, "reason": "by API"})
        assert r.status_code == 200, r.text
        tab.get_by_role("button", name="Edit the profile").click()
        tab.get_by_role("button", name="Save the profile").click()
        expect(tab.get_by_test_id("ah-in-force")).to_have_text("4.5 cm")
        expect(number).to_have_value("4.5")
        expect(save).to_be_disabled()


def test_a_h_is_set_to_the_nearest_tenth_of_a_cm(stack: Stack, tab: Page) -> None:
    with _api(stack) as client:
        pid = _new_patient(client, "AH-2", a_h=0.01)
        sign_in(tab, stack.base, path=f"/patients/{pid}")
        number, save = tab.get_by_test_id("ah-number"), tab.get_by_test_id("ah-save")

        # 2.55 cm: said to be rounded to 2.6, previewed, labelled and sent as 2.6 cm.
        number.fill("2.55")
        expect(tab.get_by_test_id("ah-rounded")).to_contain_text(
            "2.55 cm is previewed and saved as 2.6 cm"
        )
        expect(tab.get_by_test_id("radius-a_h")).to_have_text("2.60 cm")
        expect(save).to_have_text("Save a_h = 2.6 cm")
        shot(tab, "41-patient-a_h-rounded")
        _save(tab, "rounding check")
        assert abs(_a_h(client, pid) - 0.026) < 1e-9
        expect(tab.get_by_test_id("ah-in-force")).to_have_text("2.6 cm")
        expect(tab.get_by_test_id("ah-rounded")).to_have_count(0)

        # 0.04 cm rounds to 0.0 cm: the button says exactly that (a real change from 2.6).
        number.fill("0.04")
        expect(save).to_have_text("Save a_h = 0.0 cm")
        expect(tab.get_by_test_id("radius-a_h")).to_have_text("0.00 cm")
        # 2.64 is 2.6 cm, the value in force: nothing to save.
        number.fill("2.64")
        expect(save).to_be_disabled()
        expect(save).to_have_text("Save (a_h is already 2.6 cm)")

        @settings(
            max_examples=15,
            deadline=None,
            suppress_health_check=[HealthCheck.function_scoped_fixture],
        )
        @given(hundredths=st.integers(min_value=0, max_value=3000))
        def agree(hundredths: int) -> None:
            typed = Decimal(hundredths) / 100
            tenth = typed.quantize(Decimal("0.1"), rounding=ROUND_HALF_UP)
            number.fill(f"{typed:.2f}")
            expect(tab.get_by_test_id("radius-a_h")).to_have_text(f"{tenth:.2f} cm")
            if tenth == Decimal("2.6"):
                expect(save).to_have_text("Save (a_h is already 2.6 cm)")
            else:
                expect(save).to_have_text(f"Save a_h = {tenth:.1f} cm")
            expect(tab.get_by_test_id("ah-rounded")).to_have_count(0 if typed == tenth else 1)

        agree()
