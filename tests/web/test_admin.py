"""The admin's pages in the browser: the audit trail shows a therapist's a_h change (who, when,
old → new in cm, reason), newest first, filtered by patient, action and user, with older entries
paged in; the users page lists and creates users and refuses bad ones in words; a therapist
reads the audit trail (the API allows it) but not the users page; an engineer gets neither.
At 1280 and 768 px each role's top bar shows the signed-in name whole, beside every link."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import httpx
from playwright.sync_api import Page, ViewportSize, expect

from server.audit.service import record
from server.auth.models import User
from server.auth.service import create_user
from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, shot, sign_in
from tests.web.widths import each_width, screenshot

DESKTOP: ViewportSize = {"width": 1280, "height": 900}
TABLET: ViewportSize = {"width": 768, "height": 1024}
#: Rows the audit page fetches per step (``AUDIT_PAGE`` in web/src/pages/audit.tsx).
PAGE = 50


def _add_admin(stack: Stack) -> None:
    with stack.app.state.db.sessions() as db:
        create_user(db, "ada", PASSWORD, "admin", full_name="Ada Admin")
        db.commit()


@contextlib.contextmanager
def _therapist_api(stack: Stack) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        assert r.status_code == 200, r.text
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _patient(client: httpx.Client, code: str, name: str, a_h: float) -> int:
    stage = client.get("/api/stages").json()[0]["id"]
    r = client.post(
        "/api/patients", json={"code": code, "name": name, "stage_id": stage, "a_h": a_h}
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _set_a_h(client: httpx.Client, pid: int, a_h: float, reason: str) -> None:
    r = client.patch(f"/api/patients/{pid}", json={"a_h": a_h, "reason": reason})
    assert r.status_code == 200, r.text


def _expect_nav(page: Page, links: list[str]) -> None:
    """The main navigation holds exactly ``links``, in this order."""
    nav = page.get_by_role("navigation", name="Main")
    expect(nav.get_by_role("link")).to_have_text(links)


def _expect_top_bar(page: Page, who: str, name: str) -> None:
    """At each width the top bar shows ``who`` whole (no ellipsis), and the brand, every link
    of the navigation, the name and Sign out each lie inside the window, none over another;
    a screenshot of each (``<name>-<width>``). The page's size is put back afterwards."""
    size = page.viewport_size
    for width in each_width(page):
        shown = page.get_by_test_id("who")
        expect(shown).to_have_text(who)
        whole = shown.evaluate("e => e.scrollWidth <= e.clientWidth")
        assert whole, f"{width} px: the name is cut short: {shown.bounding_box()}"
        parts = [page.locator("header.top .brand"), shown, page.get_by_test_id("signout")]
        parts += page.get_by_role("navigation", name="Main").get_by_role("link").all()
        boxes = []
        for part in parts:
            box = part.bounding_box()
            assert box is not None and box["width"] > 0, (width, part)
            assert box["x"] >= 0 and box["x"] + box["width"] <= int(width), (width, part, box)
            boxes.append((part.inner_text(), box))
        for i, (a, p) in enumerate(boxes):
            for b, q in boxes[i + 1 :]:
                apart = (
                    p["x"] + p["width"] <= q["x"] + 0.5
                    or q["x"] + q["width"] <= p["x"] + 0.5
                    or p["y"] + p["height"] <= q["y"] + 0.5
                    or q["y"] + q["height"] <= p["y"] + 0.5
                )
                assert apart, f"{width} px: {a!r} {p} lies over {b!r} {q}"
        screenshot(page, f"{name}-{width}", full=False)
    assert size is not None
    page.set_viewport_size(size)


def _rows(page: Page) -> list[str]:
    return page.get_by_test_id("audit-row").all_inner_texts()


def test_an_admin_reads_a_parameter_change_filters_and_pages(stack: Stack, tab: Page) -> None:
    _add_admin(stack)
    with _therapist_api(stack) as client:
        first = _patient(client, "AU-1", "Grace Hopper", 0.03)
        second = _patient(client, "AU-2", "Alan Turing", 0.05)
        _set_a_h(client, first, 0.045, "tremor calmer: more free room")
        _set_a_h(client, second, 0.02, "drifting out of the band")
        changes = client.get("/api/audit", params={"action": "parameter_changed"}).json()
    # Older history of the second patient, more than one page of it.
    with stack.app.state.db.sessions() as db:
        tina = db.query(User).filter_by(username="tina").one()
        for n in range(PAGE + 5):
            record(db, tina, "patient_updated", entity="patient", entity_id=second,
                   old={"notes": f"n{n}"}, new={"notes": f"n{n + 1}"})  # fmt: skip
        db.commit()

    tab.set_viewport_size(DESKTOP)
    sign_in(tab, stack.base, "ada", path="/signin?next=%2Fpatients")
    _expect_nav(tab, ["Patients", "Rigs", "Audit trail", "Users", "Tokens", "API"])
    _expect_top_bar(tab, "Ada Admin (admin)", "top-bar-admin")
    tab.get_by_role("navigation", name="Main").get_by_role("link", name="Audit trail").click()
    expect(tab).to_have_url(stack.url("/audit"))
    table = tab.get_by_test_id("audit-table")
    expect(table).to_be_visible()

    # Only parameter changes: the two, newest first, with who, when, old → new in cm, reason.
    tab.get_by_label("Action", exact=True).select_option("parameter_changed")
    rows = tab.get_by_test_id("audit-row")
    expect(rows).to_have_count(2)
    expect(rows.nth(0)).to_contain_text("AU-2")
    expect(rows.nth(1)).to_contain_text("AU-1")
    row = rows.nth(1)
    expect(row.get_by_test_id("audit-who")).to_have_text("tina (therapist)")
    expect(row).to_contain_text("changed a therapy parameter")
    expect(row.get_by_test_id("change-a_h")).to_have_text("a_h: 3.0 cm → 4.5 cm")
    expect(row.get_by_test_id("audit-reason")).to_have_text("tremor calmer: more free room")
    at = next(c["at"] for c in changes if c["entity_id"] == str(first))
    expect(row.locator("td").first).to_have_attribute("title", at)
    shot(tab, "30-audit-parameter-changes-1280")

    # One patient: its changes only (created, updated, parameter changed).
    tab.get_by_label("Action", exact=True).select_option("")
    tab.get_by_label("Concerning", exact=True).select_option("patient")
    tab.get_by_label("Patient", exact=True).select_option(label="AU-1 Grace Hopper")
    expect(rows).to_have_count(3)
    assert all("AU-1" in text for text in _rows(tab))
    actions = [rows.nth(i).get_attribute("data-action") for i in range(3)]
    assert actions == ["parameter_changed", "patient_updated", "patient_created"]

    # The other patient's history is longer than a page: "older" brings in the rest.
    tab.get_by_label("Patient", exact=True).select_option(label="AU-2 Alan Turing")
    expect(rows).to_have_count(PAGE)
    older = tab.get_by_test_id("audit-older")
    older.click()
    expect(rows).to_have_count(PAGE + 5 + 3)
    expect(older).to_have_count(0)
    expect(rows.last).to_have_attribute("data-action", "patient_created")

    # A user: the admin's own sign-in is there, the therapist's rows are not.
    tab.get_by_label("Concerning", exact=True).select_option("")
    tab.get_by_label("User", exact=True).fill("ada")
    expect(rows.first).to_contain_text("signed in")
    assert all(text.split("\t")[1].startswith("ada (admin)") for text in _rows(tab)), _rows(tab)
    tab.get_by_label("User", exact=True).fill("nobody-here")
    expect(tab.get_by_test_id("audit-empty")).to_be_visible()

    tab.get_by_label("User", exact=True).fill("")
    tab.get_by_label("Action", exact=True).select_option("parameter_changed")
    expect(rows).to_have_count(2)
    tab.set_viewport_size(TABLET)
    shot(tab, "30-audit-parameter-changes-768")
    # Every kind of entry at tablet width: long values wrap, the reason column stays in view.
    tab.get_by_label("Action", exact=True).select_option("")
    expect(rows.first).to_be_visible()
    reason = tab.locator("[data-testid=audit-table] th", has_text="Reason")
    tab.wait_for_function(
        "() => { const w = document.querySelector('.table-wrap');"
        " return w.scrollWidth <= w.clientWidth + 2; }"
    )
    box = reason.bounding_box()
    assert box is not None and box["x"] + box["width"] <= TABLET["width"], box
    shot(tab, "30-audit-all-768")


def test_an_admin_lists_and_creates_users(stack: Stack, tab: Page) -> None:
    _add_admin(stack)
    tab.set_viewport_size(DESKTOP)
    sign_in(tab, stack.base, "ada", path="/signin?next=%2Fpatients")
    tab.get_by_role("navigation", name="Main").get_by_role("link", name="Users").click()
    expect(tab).to_have_url(stack.url("/users"))
    expect(tab.get_by_test_id("user-tina")).to_contain_text("therapist")
    expect(tab.get_by_test_id("user-erin")).to_contain_text("engineer")
    expect(tab.get_by_test_id("user-ada")).to_contain_text("admin")
    expect(tab.get_by_test_id("user-tina")).to_contain_text("active")

    form = tab.get_by_test_id("user-form")
    create = form.get_by_role("button", name="Create the user")
    form.get_by_label("Username").fill("tina")
    form.get_by_label("Initial password").fill("a long enough passphrase 42")
    create.click()
    expect(form.get_by_role("alert")).to_contain_text("already exists")
    form.get_by_label("Username").fill("nina")
    form.get_by_label("Initial password").fill("short")
    create.click()
    expect(form.get_by_role("alert")).to_contain_text("password")
    expect(tab.get_by_test_id("user-nina")).to_have_count(0)

    form.get_by_label("Full name").fill("Nina Nurse")
    form.get_by_label("Role").select_option("engineer")
    form.get_by_label("Initial password").fill("a long enough passphrase 42")
    create.click()
    expect(tab.get_by_test_id("user-status")).to_have_text("nina (engineer) is created.")
    expect(tab.get_by_test_id("user-nina")).to_contain_text("Nina Nurse")
    expect(form.get_by_role("alert")).to_have_count(0)
    login = {"username": "nina", "password": "a long enough passphrase 42"}
    r = httpx.post(stack.url("/api/auth/login"), json=login)
    assert r.status_code == 200, r.text
    assert r.json()["user"]["role"] == "engineer"

    tab.once("dialog", lambda dialog: dialog.accept())
    tab.get_by_test_id("user-erin").get_by_role("button", name="Deactivate").click()
    expect(tab.get_by_test_id("user-erin")).to_contain_text("deactivated")
    shot(tab, "31-users-1280")
    tab.set_viewport_size(TABLET)
    shot(tab, "31-users-768")

    # Both changes are in the audit trail, by the admin.
    tab.goto(stack.url("/audit"))
    tab.get_by_label("Concerning", exact=True).select_option("user")
    rows = tab.get_by_test_id("audit-row")
    expect(rows.filter(has_text="created a user")).to_contain_text("nina")
    changed = rows.filter(has_text="changed a user")
    expect(changed.get_by_test_id("audit-who")).to_have_text("ada (admin)")
    expect(changed.get_by_test_id("change-active")).to_have_text("active: yes → no")


def test_a_therapist_reads_the_audit_trail_but_not_the_users(stack: Stack, tab: Page) -> None:
    sign_in(tab, stack.base, "tina", path="/signin?next=%2Fpatients")
    _expect_nav(tab, ["Patients", "Rigs", "Audit trail", "API"])
    _expect_top_bar(tab, "Tina Therapist (therapist)", "top-bar-therapist")
    tab.goto(stack.url("/users"))
    expect(tab.get_by_test_id("not-allowed")).to_contain_text("(therapist) is not allowed")
    expect(tab.get_by_test_id("users-table")).to_have_count(0)
    shot(tab, "32-users-therapist-refused")
    tab.goto(stack.url("/audit"))
    row = tab.get_by_test_id("audit-row").first
    expect(row).to_contain_text("signed in")
    # The audit rows carry names only; roles come from the admin-only users list.
    expect(row.get_by_test_id("audit-who")).to_have_text("tina (role not shown)")


def test_an_engineer_gets_neither_page(stack: Stack, tab: Page) -> None:
    sign_in(tab, stack.base, "erin", path="/signin?next=%2Fengineering")
    _expect_nav(tab, ["Rigs", "Tokens", "API"])
    _expect_top_bar(tab, "Erin Engineer (engineer)", "top-bar-engineer")
    for path in ("/users", "/audit"):
        tab.goto(stack.url(path))
        expect(tab.get_by_test_id("not-allowed")).to_contain_text("(engineer) is not allowed")
    expect(tab.get_by_test_id("audit-table")).to_have_count(0)
    shot(tab, "33-audit-engineer-refused")
    # The page mirrors the API's rule.
    with httpx.Client(base_url=stack.base) as client:
        client.post("/api/auth/login", json={"username": "erin", "password": PASSWORD})
        assert client.get("/api/audit").status_code == 403
        assert client.get("/api/users").status_code == 403
