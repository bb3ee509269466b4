"""The API's routers are registered explicitly (server/routes.py): every domain that has a
router is in the list, and the app serves each one's paths."""

from __future__ import annotations

import importlib
from pathlib import Path

import server
from server.app import create_app
from server.routes import ROUTERS
from server.settings import Settings


def _domains_with_a_router() -> list[str]:
    root = Path(server.__file__).parent
    return sorted(p.parent.name for p in root.glob("*/router.py"))


def test_every_domain_router_is_registered() -> None:
    domains = _domains_with_a_router()
    assert {"patients", "sessions", "auth", "rigs"} <= set(domains)  # the scan finds them
    for name in domains:
        module = importlib.import_module(f"server.{name}.router")
        assert any(module.router is r for r in ROUTERS), f"server/{name}/router.py not registered"
    assert len({id(r) for r in ROUTERS}) == len(ROUTERS)  # none twice


def test_the_app_serves_every_registered_router(settings: Settings) -> None:
    """Each router's documented paths are in the app's OpenAPI document (what the
    engineers' API and the dashboard's typed client are built from)."""
    app = create_app(settings, bridge=False)
    documented = set(app.openapi()["paths"])
    for router in ROUTERS:
        paths = {
            str(getattr(route, "path", ""))
            for route in router.routes
            if getattr(route, "include_in_schema", False)
        }
        assert paths <= documented, paths - documented
    assert {"/api/patients", "/api/sessions", "/api/auth/login"} <= documented
