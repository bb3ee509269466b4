"""The dashboard's built files sent precompressed (issue 23): over real HTTP (the server on
a loopback port), a client that accepts gzip gets the build's ``.gz`` with
``Content-Encoding: gzip`` and the file's bytes once decompressed, one without
``Accept-Encoding`` (or refusing every coding) the file itself, every answer of such a file
``Vary: Accept-Encoding`` and the hashed ones cached for a year; Chromium, which accepts
Brotli, gets the ``.br`` and loads the dashboard from it, at 1280 and 768 px."""

from __future__ import annotations

import gzip
import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Page, expect

from server.static import accepted
from tests.web.conftest import Stack
from tests.web.widths import each_width, screenshot

IMMUTABLE = "public, max-age=31536000, immutable"


@pytest.fixture
def plain(stack: Stack) -> Iterator[httpx.Client]:
    """An HTTP client that sends no Accept-Encoding at all (httpx adds one by default)."""
    with httpx.Client(base_url=stack.base) as client:
        del client.headers["accept-encoding"]
        yield client


def _built(stack: Stack, dashboard: Path) -> dict[str, Path]:
    """The URL and built file of the page's script and style sheet, and of the API
    documentation's two large bundles."""
    page = httpx.get(stack.url("/")).text
    found = re.findall(r'(?:src|href)="(/assets/[^"]+\.(?:js|css))"', page)
    assert {Path(u).suffix for u in found} == {".js", ".css"}, page
    files = {u: dashboard / u.lstrip("/") for u in found}
    files["/redoc/redoc.standalone.js"] = dashboard / "redoc" / "redoc.standalone.js"
    files["/docs/assets/swagger-ui-bundle.js"] = dashboard / "swagger" / "swagger-ui-bundle.js"
    return files


def _raw(client: httpx.Client, url: str, coding: str | None) -> tuple[httpx.Response, bytes]:
    """The answer to GET ``url`` with ``Accept-Encoding: coding`` (none if None) and its body
    as it came over the wire (not decoded)."""
    headers = {} if coding is None else {"Accept-Encoding": coding}
    with client.stream("GET", url, headers=headers) as response:
        return response, b"".join(response.iter_raw())


def test_files_are_sent_compressed_when_accepted(
    stack: Stack, dashboard: Path, plain: httpx.Client
) -> None:
    for url, path in _built(stack, dashboard).items():
        original = path.read_bytes()
        packed, body = _raw(plain, url, "gzip")
        assert packed.status_code == 200, url
        assert packed.headers["content-encoding"] == "gzip", url
        assert packed.headers["vary"] == "Accept-Encoding", url
        assert gzip.decompress(body) == original, url
        assert len(body) < 0.5 * len(original), (url, len(body), len(original))
        for refused in (None, "identity", "gzip;q=0, br;q=0, *;q=0"):
            whole, body = _raw(plain, url, refused)
            assert "content-encoding" not in whole.headers, (url, refused)
            assert whole.headers["vary"] == "Accept-Encoding", url
            assert body == original, (url, refused)
        # q-values: gzip, not the refused Brotli; "*" takes the preferred (Brotli)
        assert _raw(plain, url, "br;q=0, gzip;q=0.5")[0].headers["content-encoding"] == "gzip"
        assert _raw(plain, url, "*")[0].headers["content-encoding"] == "br"
        if url.startswith("/assets/"):  # hashed: cached for a year, whatever the encoding
            assert packed.headers["cache-control"] == IMMUTABLE
            assert whole.headers["cache-control"] == IMMUTABLE
        assert packed.headers["etag"] != whole.headers["etag"], url  # two representations


def test_small_files_have_no_variant(stack: Stack, plain: httpx.Client) -> None:
    """The page itself and the icon are under 1 KiB: no variant, so no Vary either."""
    for url in ("/", "/favicon.svg"):
        response, _ = _raw(plain, url, "gzip, br")
        assert response.status_code == 200
        assert "content-encoding" not in response.headers and "vary" not in response.headers


def test_accept_encoding_is_read_with_its_q_values() -> None:
    assert accepted("gzip, deflate, br, zstd") == {"gzip", "deflate", "br", "zstd"}
    assert accepted("br;q=0, gzip;q=0.8") == {"gzip"}
    assert accepted("*;q=0.1, br;q=0") == {"*", "gzip"}
    assert accepted("GZIP ; Q=1") == {"gzip"}
    assert accepted("") == set() and accepted("gzip;q=oops") == set()


def test_chromium_loads_the_dashboard_from_the_brotli_files(
    stack: Stack, dashboard: Path, tab: Page
) -> None:
    encodings: dict[str, str] = {}
    tab.on("response", lambda r: encodings.update({r.url: r.headers.get("content-encoding", "")}))
    tab.goto(stack.url("/"))
    for width in each_width(tab):
        expect(tab.get_by_label("Username")).to_be_visible()  # the script ran
        screenshot(tab, f"compressed-signin-{width}")
    assets = {u: e for u, e in encodings.items() if "/assets/" in u}
    assert assets and set(assets.values()) == {"br"}, encodings
    url = next(u for u in assets if u.endswith(".js"))
    response = tab.goto(url)
    assert response is not None and response.headers["content-encoding"] == "br"
    built = dashboard / "assets" / url.rsplit("/", 1)[-1]
    assert response.body() == built.read_bytes()  # Chromium decoded the build's .br
