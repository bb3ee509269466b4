"""The dashboard's typed API client is generated from the server's own OpenAPI document:
a change of the API that is not regenerated (``rehab web client``) fails here, and so does
page code that no longer type-checks against it."""

from __future__ import annotations

from pathlib import Path

from server.web import WEB_ROOT, install_if_needed, run_node, stale_reason
from server.webclient import generate_client


def test_the_generated_client_matches_the_server(tmp_path: Path) -> None:
    fresh = generate_client(WEB_ROOT, tmp_path / "schema.d.ts")
    committed = WEB_ROOT / "src" / "api" / "schema.d.ts"
    assert committed.read_text() == fresh.read_text(), (
        "web/src/api/schema.d.ts is stale against create_app().openapi(): "
        "run `rehab web client` and commit it"
    )
    for name, source in (("glossary.ts", "server/glossary.py"),
                         ("constants.ts", "controller.law and controller.protocol")):  # fmt: skip
        committed = WEB_ROOT / "src" / "api" / name
        assert committed.read_text() == (tmp_path / name).read_text(), (
            f"web/src/api/{name} is stale against {source}: run `rehab web client` and commit it"
        )


def test_the_dashboard_type_checks_against_the_client() -> None:
    install_if_needed(WEB_ROOT)
    run_node([str(WEB_ROOT / "node_modules" / "typescript" / "bin" / "tsc"), "--noEmit"])


def test_a_missing_or_old_build_is_stale(tmp_path: Path) -> None:
    root = tmp_path / "web"
    (root / "src").mkdir(parents=True)
    source = root / "src" / "main.tsx"
    source.write_text("export {};\n")
    assert stale_reason(root) == "web/dist is missing"
    (root / "dist").mkdir()
    index = root / "dist" / "index.html"
    index.write_text("<!doctype html>")
    import os

    os.utime(source, (index.stat().st_mtime + 5, index.stat().st_mtime + 5))
    assert stale_reason(root) == "web/dist is older than its sources"
    os.utime(index, (source.stat().st_mtime + 5, source.stat().st_mtime + 5))
    assert stale_reason(root) is None
