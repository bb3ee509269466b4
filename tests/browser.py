"""Headless Chromium for every browser test and benchmark (the dashboard's ``tests/web``, the
3D view's ``tests/viewer``, ``benchmarks/viewer_*.py``): one launch rule.

Chromium is ``/usr/bin/chromium`` (``REHAB_CHROMIUM`` to override). Without it the tests are
skipped with a message saying how to install it, unless ``REHAB_REQUIRE_BROWSER=1`` (set by
``.ci/run``), which makes them fail instead. ``--enable-unsafe-swiftshader`` gives WebGL in
software (the 3D view) on a machine without a GPU."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["CHROMIUM", "CHROMIUM_ARGS", "chromium", "require_chromium"]

CHROMIUM = os.environ.get("REHAB_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--enable-unsafe-swiftshader",
]


def require_chromium() -> str:
    """Chromium's path; skip (fail with ``REHAB_REQUIRE_BROWSER=1``) when it is missing."""
    if Path(CHROMIUM).is_file():
        return CHROMIUM
    import pytest

    message = (
        f"Chromium not found at {CHROMIUM}: install it with `sudo apt-get install chromium` "
        "(Debian) or set REHAB_CHROMIUM to its path"
    )
    if os.environ.get("REHAB_REQUIRE_BROWSER") == "1":
        pytest.fail(message + " (REHAB_REQUIRE_BROWSER=1: the browser tests must run)")
    pytest.skip(message)


@contextmanager
def chromium() -> Iterator[Any]:
    """A launched headless Chromium (Playwright ``Browser``), closed on exit."""
    path = require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=path, headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()
