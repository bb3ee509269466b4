"""The application factory."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError

from controller.law import ParameterError
from server.db import Database
from server.errors import DomainError
from server.settings import Settings, get_settings

log = logging.getLogger("rehab.server")


def create_app(settings: Settings | None = None, *, bridge: bool | None = None) -> FastAPI:
    """A configured app. ``bridge`` (default: ``settings.zenoh_enabled``) starts the Zenoh
    bridge with the app's lifespan."""
    settings = (settings or get_settings()).checked()
    db = Database(settings.database_url)
    use_bridge = settings.zenoh_enabled if bridge is None else bridge

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        from server.bootstrap import ensure_reference_data

        ensure_reference_data(db)
        if use_bridge:
            from server.bridge.service import Bridge

            app.state.bridge = Bridge(settings, db).start()
        try:
            yield
        finally:
            if app.state.bridge is not None:
                app.state.bridge.stop()

    app = FastAPI(
        title="rehab session server",
        version="0.1.0",
        description="Patients, recovery stages, sessions and their full-rate telemetry.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.bridge = None

    @app.exception_handler(DomainError)
    async def _domain(_: Request, exc: DomainError) -> JSONResponse:
        return JSONResponse(status_code=exc.status, content={"detail": exc.message})

    @app.exception_handler(ParameterError)
    async def _parameter(_: Request, exc: ParameterError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc), "parameter": exc.name})

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        log.info("integrity error: %s", exc.orig)
        return JSONResponse(status_code=409, content={"detail": "conflicts with existing data"})

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        errors: list[dict[str, Any]] = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        return JSONResponse(status_code=422, content={"detail": errors})

    from server.routes import include_all

    include_all(app)
    return app
