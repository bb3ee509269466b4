"""Every router of the API, registered in one place."""

from __future__ import annotations

from fastapi import FastAPI


def include_all(app: FastAPI) -> None:
    from server.audit.router import router as audit
    from server.auth.router import router as auth
    from server.ops.router import router as ops

    for router in (auth, audit, ops):
        app.include_router(router)
    for name in ("stages", "patients", "rigs", "sessions", "viewer", "insight", "display"):
        try:
            module = __import__(f"server.{name}.router", fromlist=["router"])
        except ModuleNotFoundError as exc:
            if exc.name != f"server.{name}.router":
                raise
            continue
        app.include_router(module.router)
