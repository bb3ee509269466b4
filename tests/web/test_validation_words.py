"""Validation messages in words, under their field (issue 23): a patient code with a space
is refused by the page in words (the browser said "Please match the requested format"), a
future date of birth by the server in words (the page showed "date_of_birth: Value error,
date_of_birth … is in the future"); at 1280 and 768 px."""

from __future__ import annotations

from playwright.sync_api import Page, expect

from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot


def test_the_patient_forms_problems_are_in_words_under_their_fields(
    stack: Stack, tab: Page
) -> None:
    sign_in(tab, stack.base, path="/patients")
    for width in each_width(tab):
        tab.get_by_role("button", name="New patient").click()
        form = tab.get_by_test_id("patient-form")
        code = form.get_by_label("Code")
        code.fill("P 7")
        form.get_by_label("Name").fill("Ada Lovelace")
        assert code.get_attribute("pattern") is None  # no browser message of its own
        form.get_by_role("button", name="Create the patient").click()
        problem = form.get_by_test_id("patient-problem-code")
        expect(problem).to_have_text(
            "The code may hold only letters, digits, '-' and '_' (no spaces)."
        )
        expect(code).to_have_attribute("aria-invalid", "true")
        code.fill(f"P-{width}")
        form.get_by_label("Date of birth").fill("2999-01-01")
        form.get_by_role("button", name="Create the patient").click()
        born = form.get_by_test_id("patient-problem-date_of_birth")
        expect(born).to_have_text("2999-01-01 is in the future")
        expect(form.get_by_test_id("patient-problem-code")).to_have_count(0)
        assert "Value error" not in form.inner_text()
        assert "date_of_birth" not in form.inner_text()
        screenshot(tab, f"patient-form-words-{width}")
