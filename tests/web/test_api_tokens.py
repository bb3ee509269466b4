"""The API tokens page (issue 23), at 1280 and 768 px: an engineer creates a token (90 days
unless changed), sees its secret once and copies it, the copied secret works as a bearer
token against the server, the token is listed, and revoking it asks first and then the
secret is refused; an admin has the page too; a therapist has no link and is refused in
words, without the page asking the server for tokens."""

from __future__ import annotations

from datetime import timedelta

import httpx
from playwright.sync_api import Locator, Page, Request, expect
from sqlalchemy import select

from server.auth.models import ApiToken
from server.auth.service import create_user
from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, sign_in
from tests.web.widths import each_width, screenshot


def _lifetime(stack: Stack, name: str) -> timedelta:
    """How long after its creation the token ``name`` expires, as the server stored it."""
    with stack.app.state.db.sessions() as db:
        token = db.scalars(select(ApiToken).where(ApiToken.name == name)).one()
        assert token.expires_at is not None
        lifetime: timedelta = token.expires_at - token.created_at
        return lifetime


def _me(stack: Stack, secret: str) -> httpx.Response:
    """GET /api/auth/me with ``secret`` as a bearer token, as a script sends it."""
    return httpx.get(stack.url("/api/auth/me"), headers={"Authorization": f"Bearer {secret}"})


def _nav(page: Page) -> Locator:
    return page.get_by_role("navigation", name="Main")


def test_an_engineer_creates_copies_and_revokes_a_token(stack: Stack, tab: Page) -> None:
    tab.context.grant_permissions(["clipboard-read", "clipboard-write"], origin=stack.base)
    sign_in(tab, stack.base, username="erin", path="/engineering")
    tab.get_by_role("navigation", name="Main").get_by_role("link", name="Tokens").click()
    expect(tab).to_have_url(stack.url("/tokens"))
    for width, days in zip(each_width(tab), (None, 7), strict=True):
        name = f"export {width}"
        form = tab.get_by_test_id("token-form")
        expect(form.get_by_label("Expires in (days)")).to_have_value("90")
        # Refused in words beside the field, not sent: no name, 0 days.
        form.get_by_label("Expires in (days)").fill("0")
        form.get_by_role("button", name="Create token").click()
        expect(tab.get_by_test_id("token-name-error")).to_contain_text("Enter a name")
        expect(tab.get_by_test_id("token-days-error")).to_contain_text("from 1 to 3650")
        form.get_by_label("Name").fill(name)
        form.get_by_label("Expires in (days)").fill(str(days or 90))
        expect(tab.get_by_test_id("token-expiry")).to_contain_text("expires on")
        form.get_by_role("button", name="Create token").click()

        secret_box = tab.get_by_test_id("token-secret")
        expect(secret_box).to_contain_text("shown only this once")
        secret = tab.get_by_test_id("token-value").input_value()
        assert secret.startswith("rhb_")
        # Its expiry and creation are stamped by two calls of the server's clock.
        assert abs(_lifetime(stack, name) - timedelta(days=days or 90)) < timedelta(seconds=5)
        tab.get_by_test_id("token-copy").click()
        expect(tab.get_by_test_id("token-copied")).to_have_text("Copied to the clipboard.")
        assert tab.evaluate("navigator.clipboard.readText()") == secret
        me = _me(stack, secret)
        assert me.status_code == 200 and me.json()["username"] == "erin", me.text
        screenshot(tab, f"tokens-created-{width}")

        row = tab.get_by_test_id("tokens-table").get_by_role("row").filter(has_text=name)
        expect(row).to_contain_text(secret[:12])
        expect(row).to_contain_text("active")
        expect(row).not_to_contain_text(secret[12:])  # the list never shows the secret
        # Revoke asks first: "Keep it" keeps it.
        row.get_by_role("button", name="Revoke").click()
        dialog = tab.get_by_test_id("revoke-confirm")
        expect(dialog).to_contain_text(f"Revoke “{name}”?")
        screenshot(tab, f"tokens-revoke-question-{width}", full=False)
        dialog.get_by_role("button", name="Keep it").click()
        expect(dialog).to_have_count(0)
        assert _me(stack, secret).status_code == 200
        row.get_by_role("button", name="Revoke").click()
        dialog.get_by_role("button", name="Revoke it").click()
        expect(tab.get_by_test_id("token-status")).to_contain_text(f"“{name}” is revoked")
        expect(row).to_contain_text("revoked")
        expect(row.get_by_role("button", name="Revoke")).to_have_count(0)
        expect(secret_box).to_have_count(0)  # the revoked token's secret is no longer shown
        assert _me(stack, secret).status_code == 401
        screenshot(tab, f"tokens-revoked-{width}")


def test_an_admin_has_the_page_and_a_therapist_is_refused(stack: Stack, tab: Page) -> None:
    with stack.app.state.db.sessions() as db:
        create_user(db, "ada", PASSWORD, "admin", full_name="Ada Admin")
        db.commit()
    sign_in(tab, stack.base, username="ada", path="/tokens")
    for width in each_width(tab):
        expect(tab.get_by_role("heading", name="API tokens")).to_be_visible()
        expect(_nav(tab).get_by_role("link", name="Tokens")).to_be_visible()
        expect(tab.get_by_test_id("tokens-none")).to_have_text("You have no tokens yet.")
        # The navigation of an admin (six links) still fits one row beside the buttons.
        fits = "document.documentElement.scrollWidth <= window.innerWidth"
        assert tab.evaluate(fits), width
        screenshot(tab, f"tokens-admin-{width}")
    tab.get_by_test_id("signout").click()
    tab.get_by_label("Username").wait_for()

    asked: list[str] = []

    def watch(request: Request) -> None:
        if "/api/auth/tokens" in request.url:
            asked.append(request.url)

    tab.on("request", watch)
    sign_in(tab, stack.base, username="tina", path="/tokens")
    for width in each_width(tab):
        expect(tab.get_by_test_id("not-allowed")).to_have_text(
            "API tokens are for engineers and administrators. Your account's role (therapist) "
            "is not allowed to open it; ask an administrator."
        )
        expect(_nav(tab).get_by_role("link", name="Rigs")).to_be_visible()  # drawn, and:
        expect(_nav(tab).get_by_role("link", name="Tokens")).to_have_count(0)
        expect(tab.get_by_test_id("token-form")).to_have_count(0)
        screenshot(tab, f"tokens-therapist-refused-{width}")
    assert asked == []
