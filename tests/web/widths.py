"""The two widths every dashboard page is tried at (issue 23's browser tests): a desktop at
1280x800 and a tablet at 768x1024, and where their screenshots go."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from playwright.sync_api import Page, ViewportSize

WIDTHS: tuple[tuple[str, ViewportSize], ...] = (
    ("1280", {"width": 1280, "height": 800}),
    ("768", {"width": 768, "height": 1024}),
)
#: Screenshots to look at (outside the repository).
SHOTS = Path("/work/scratch/shots")


def each_width(page: Page, reload: bool = True) -> Iterator[str]:
    """For each of :data:`WIDTHS`: the page at that size (reloaded, so that charts are sized
    afresh, unless ``reload`` is false), and the width's name ("1280", "768")."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    for width, size in WIDTHS:
        page.set_viewport_size(size)
        if reload:
            page.reload()
        yield width


def screenshot(page: Page, name: str, full: bool = True) -> Path:
    """A screenshot of the page under :data:`SHOTS` as ``<name>.png``."""
    path = SHOTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=full, timeout=60_000)
    return path
