"""The application factory.

Every failure answers with RFC 9457 problem details (``server.errors``): domain refusals,
HTTP errors (unknown route, wrong method), validation errors (with ``errors`` per field),
parameter errors of the law, integrity conflicts, and unexpected errors (a 500 that names
nothing internal; the traceback goes to the log). The request guard (``server.ops.guard``)
runs before routing: body size limit, no control characters in the URL or in JSON strings.
``/docs`` is Swagger UI 5 from npm ``swagger-ui-dist``, built into the dashboard (no CDN).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from sqlalchemy.exc import DataError, IntegrityError, OperationalError
from starlette.exceptions import HTTPException

from controller.law import ParameterError
from server.allow import method_not_allowed
from server.db import Database
from server.errors import (
    CONFLICT,
    INTERNAL,
    PROBLEM_RESPONSES,
    UNAVAILABLE,
    VALIDATION,
    DomainError,
    field_error,
    problem,
    problem_of,
    validation_detail,
    validation_message,
)
from server.ops.guard import RequestGuard
from server.ports import BridgePort
from server.settings import Settings, get_settings
from server.static import precompressed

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

            port: BridgePort = Bridge(settings, db).start()  # mypy: it implements the port
            app.state.bridge = port
        try:
            yield
        finally:
            hub = getattr(app.state, "viewer_hub", None)
            if hub is not None:  # the 3D views' viser servers and threads, before the bridge
                hub.stop_all()
            if app.state.bridge is not None:
                app.state.bridge.stop()

    app = FastAPI(
        title="rehab session server",
        version="0.1.0",
        description="Patients, recovery stages, sessions and their full-rate telemetry.",
        lifespan=lifespan,
        docs_url=None,  # served from local files below
        redoc_url=None,  # the dashboard serves /redoc (server.web)
        responses=PROBLEM_RESPONSES,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.bridge = None
    _problem_handlers(app)
    app.add_middleware(RequestGuard, max_body=settings.max_body_bytes)

    from server.routes import include_all

    include_all(app)
    __import__("server.web", fromlist=["attach"]).attach(app)  # the dashboard, last (SPA fallback)
    return app


def _problem_handlers(app: FastAPI) -> None:
    """Map every exception the API can meet to one problem-details response."""

    @app.exception_handler(DomainError)
    async def _domain(request: Request, exc: DomainError) -> Response:
        return problem_of(exc, request.url.path)

    @app.exception_handler(HTTPException)
    async def _http(request: Request, exc: HTTPException) -> Response:
        if exc.status_code == 405:  # Starlette's Allow names one route's methods (server.allow)
            refusal = method_not_allowed(app.routes, request.url.path, request.method)
            return problem_of(refusal, request.url.path)
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return problem(
            exc.status_code,
            detail,
            type="about:blank",
            instance=request.url.path,
            headers=exc.headers,
        )

    @app.exception_handler(ParameterError)
    async def _parameter(request: Request, exc: ParameterError) -> Response:
        return problem(
            422,
            str(exc),
            type=VALIDATION,
            instance=request.url.path,
            parameter=exc.name,
            errors=[field_error([exc.name], str(exc), "parameter_out_of_bounds")],
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> Response:
        errors = [_field(e) for e in exc.errors()]
        return problem(
            422,
            validation_detail(errors),
            type=VALIDATION,
            instance=request.url.path,
            errors=errors,
        )

    for error, answer in _DATABASE_ERRORS.items():
        app.add_exception_handler(error, _database_problem(*answer))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> Response:
        log.exception("unexpected error in %s %s", request.method, request.url.path)
        return problem(
            500,
            "the server met an unexpected error; it is logged for the engineers",
            type=INTERNAL,
            instance=request.url.path,
        )

    _swagger(app, app.state.settings.web_dir)


#: Database errors that reach the API: status, what the page shows, problem type, headers.
#: A DataError is defence in depth (the schemas and the request guard refuse such values
#: first); an OperationalError is a busy or unreachable database, never a 500.
_DATABASE_ERRORS: dict[type[Exception], tuple[int, str, str, dict[str, str]]] = {
    IntegrityError: (409, "conflicts with existing data", CONFLICT, {}),
    DataError: (422, "a value cannot be stored (out of range or not valid text)", VALIDATION, {}),
    OperationalError: (
        503,
        "the database is busy or unavailable; try again in a moment",
        UNAVAILABLE,
        {"Retry-After": "1"},
    ),
}


def _database_problem(
    status: int, detail: str, kind: str, headers: dict[str, str]
) -> Callable[[Request, Exception], Awaitable[Response]]:
    async def handle(request: Request, exc: Exception) -> Response:
        log.warning("%s: %s", type(exc).__name__, getattr(exc, "orig", exc))
        return problem(status, detail, type=kind, instance=request.url.path, headers=headers)

    return handle


def _field(error: Any) -> dict[str, Any]:
    loc = [p for p in error.get("loc", ()) if isinstance(p, str | int)]
    return field_error(loc, validation_message(error), str(error.get("type", "")))


def _swagger(app: FastAPI, web_dir: str = "") -> None:
    """``/docs``: Swagger UI 5 (reads OpenAPI 3.1), copied from npm ``swagger-ui-dist`` into
    the dashboard build (``dist/swagger``); offline. Until the dashboard is built the page is a
    503 that says how to build it (``/openapi.json`` is served either way)."""
    from fastapi.openapi.docs import get_swagger_ui_html
    from fastapi.responses import FileResponse, HTMLResponse

    from server.web import dist_dir, inside

    built = dist_dir(web_dir) / "swagger"

    @app.get("/docs/assets/{rel:path}", include_in_schema=False)
    async def docs_asset(rel: str, request: Request) -> FileResponse:
        """A file of Swagger UI (a 404 until the dashboard is built, or for any other path),
        precompressed when accepted."""
        return precompressed(inside(built, rel), request, {"Cache-Control": "no-cache"})

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        if not (built / "swagger-ui-bundle.js").is_file():
            return HTMLResponse(_DOCS_NOT_BUILT, status_code=503)
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} — API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon-32x32.png",
            # No badge from the online validator: nothing leaves the server.
            swagger_ui_parameters={"validatorUrl": None},
        )


_DOCS_NOT_BUILT = """<!doctype html><html lang="en"><meta charset="utf-8">
<title>rehab API documentation not built</title>
<body style="font-family: sans-serif; max-width: 40em; margin: 3em auto">
<h1>Swagger UI is not built</h1>
<p>It comes with the dashboard: run <code>rehab web build</code>, then reload this page.
The OpenAPI document itself is at <a href="/openapi.json">/openapi.json</a>.</p>
</body></html>"""
