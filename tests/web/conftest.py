"""Browser tests of the dashboard: the real server (uvicorn on a loopback port, a SQLite
file, the real Zenoh bridge when a simulated rig is wanted) and headless Debian Chromium
driven by Playwright.

Chromium is launched by :mod:`tests.browser` (``/usr/bin/chromium``, skipped with a message when
missing unless ``REHAB_REQUIRE_BROWSER=1``). Every test leaves a screenshot of the page under
``tests/web/screenshots/`` (768 px wide, a tablet beside the rig).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn
from argon2 import PasswordHasher
from playwright.sync_api import Browser, Page, Request, ViewportSize, expect
from pydantic import SecretStr

import server.auth.service as auth_service
from controller.law.presets import SIM_DEFAULT
from controller.runtime.limits import RuntimeLimits
from controller.runtime.node import RigNode, simulated_rig
from server.app import create_app
from server.auth.service import create_user
from server.settings import Settings
from server.web import attach, build_if_stale
from tests.browser import chromium
from tests.runtime.conftest import free_port
from tests.server.conftest import PASSWORD, SECRET, migrate

SCREENSHOTS = Path(__file__).parent / "screenshots"
# A shared 2-core machine can be slow: wait up to 15 s for what the page should show.
expect.set_options(timeout=15_000)
TABLET: ViewportSize = {"width": 768, "height": 1024}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "tab" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.browser)


@pytest.fixture(scope="module")
def chromium_browser() -> Iterator[Browser]:
    """Headless Debian Chromium (:func:`tests.browser.chromium`), one per test module."""
    with chromium() as launched:
        yield launched


@pytest.fixture
def tab(chromium_browser: Browser) -> Iterator[Page]:
    """A fresh browser context (no cookies) at tablet width, and its page."""
    context = chromium_browser.new_context(viewport=TABLET, locale="en-GB", accept_downloads=True)
    # The 3D view (WebGL in software) is switched off here: VIEWER's own tests drive it, and
    # two CPU cores cannot render it beside the dashboard's live charts. The page offers the
    # same switch to a slow tablet.
    context.add_init_script("localStorage.setItem('rehab.viewer', 'off')")
    page = context.new_page()
    page.set_default_timeout(30_000)
    try:
        yield page
    finally:
        context.close()


@pytest.fixture(scope="session")
def dashboard() -> Path:
    """``web/dist``, built when missing or stale (the same rule as ``rehab server``)."""
    from server.web import WEB_ROOT

    build_if_stale(WEB_ROOT)
    return WEB_ROOT / "dist"


@pytest.fixture(autouse=True)
def fast_password_hashing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Argon2id with the smallest cost (as in the server tests)."""
    monkeypatch.setattr(
        auth_service, "_HASHER", PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)
    )


@dataclass
class Stack:
    """A running server (and optionally a simulated rig) for one test."""

    base: str
    app: Any
    rig: RigNode | None = None
    offsite: list[str] = field(default_factory=list)

    def url(self, path: str) -> str:
        return self.base + path


def _serve(app: Any, port: int) -> tuple[uvicorn.Server, threading.Thread]:
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    end = time.monotonic() + 20.0
    while not server.started:
        if time.monotonic() > end or not thread.is_alive():
            raise RuntimeError("the test server did not start")
        time.sleep(0.05)
    return server, thread


def _prepare(database_url: str) -> None:
    migrate(database_url)
    app = create_app(
        Settings(database_url=database_url, secret_key=SecretStr(SECRET), zenoh_enabled=False),
        bridge=False,
    )
    with app.state.db.sessions() as db:
        create_user(db, "tina", PASSWORD, "therapist", full_name="Tina Therapist")
        create_user(db, "erin", PASSWORD, "engineer", full_name="Erin Engineer")
        db.commit()
    app.state.db.engine.dispose()


@pytest.fixture
def database_url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'web.db'}"


def _stack(database_url: str, tmp_path: Path, with_rig: bool) -> Iterator[Stack]:
    _prepare(database_url)
    node: RigNode | None = None
    connect: list[str] = []
    if with_rig:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        node = RigNode(
            "rig-web",
            simulated_rig("tremor"),
            params=SIM_DEFAULT.replace(a_h=0.03),
            limits=RuntimeLimits(overrun_streak=100_000, watchdog_s=30.0),
            listen=[endpoint],
            journal_dir=tmp_path / "journal",
        )
        node.__enter__()
        connect = [endpoint]
    settings = Settings(
        database_url=database_url,
        secret_key=SecretStr(SECRET),
        zenoh_enabled=with_rig,
        zenoh_connect=connect,
    )
    try:
        with served(settings, node) as stack:
            yield stack
    finally:
        if node is not None:
            node.__exit__(None, None, None)


@contextmanager
def served(settings: Settings, node: RigNode | None = None) -> Iterator[Stack]:
    """The server of ``settings`` (its bridge when Zenoh is enabled, the dashboard) on a
    loopback port; ``node`` is the rig the stack names."""
    app = create_app(settings, bridge=settings.zenoh_enabled)
    attach(app)
    port = free_port()
    server, thread = _serve(app, port)
    try:
        yield Stack(base=f"http://127.0.0.1:{port}", app=app, rig=node)
    finally:
        server.should_exit = True
        thread.join(timeout=15.0)
        app.state.db.engine.dispose()


@pytest.fixture
def stack(database_url: str, tmp_path: Path, dashboard: Path) -> Iterator[Stack]:
    """The server without a rig (no Zenoh)."""
    yield from _stack(database_url, tmp_path, with_rig=False)


@pytest.fixture
def rig_stack(database_url: str, tmp_path: Path, dashboard: Path) -> Iterator[Stack]:
    """The server with its Zenoh bridge and a simulated rig on loopback."""
    yield from _stack(database_url, tmp_path, with_rig=True)


def watch_origin(page: Page, base: str) -> list[str]:
    """Every request the page makes that leaves ``base`` (should stay empty)."""
    offsite: list[str] = []

    def check(request: Request) -> None:
        url = request.url
        if not (url.startswith(base + "/") or url == base or url.startswith(("data:", "blob:"))):
            offsite.append(url)

    page.on("request", check)
    return offsite


def shot(page: Page, name: str, full: bool = True) -> Path:
    """A screenshot (of the whole page, or the viewport) under tests/web/screenshots/."""
    SCREENSHOTS.mkdir(exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    if full:  # a sticky bar would be drawn at the scroll offset, over the content
        page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(path), full_page=full, timeout=60_000)
    return path


def sign_in(page: Page, base: str, username: str = "tina", path: str = "/") -> None:
    page.goto(base + path)
    page.get_by_label("Username").fill(username)
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_test_id("who").wait_for()


def wait_until(predicate: Callable[[], Any], timeout: float = 20.0) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError("condition not met in time")
