"""Health, readiness and Prometheus metrics."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request, Response
from prometheus_client import CONTENT_TYPE_LATEST
from sqlalchemy import text

from server.errors import DomainError
from server.media import TEXT, only
from server.ops.metrics import exposition
from server.ports import bridge_of

router = APIRouter(tags=["operations"])


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """The process answers."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request) -> dict[str, object]:
    """The database answers, the Zenoh bridge (when enabled) is open and its writes to the
    database succeed; else 503."""
    start = time.perf_counter()
    try:
        with request.app.state.db.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        raise DomainError(503, f"database unavailable: {type(exc).__name__}") from exc
    bridge = bridge_of(request)
    if request.app.state.settings.zenoh_enabled and (bridge is None or not bridge.running):
        raise DomainError(503, "zenoh bridge not running")
    storage_error = str(getattr(bridge, "storage_error", "") or "")
    if storage_error:
        raise DomainError(503, f"database writes failing: {storage_error}")
    return {"status": "ready", "database_ms": (time.perf_counter() - start) * 1000}


@router.get(
    "/metrics",
    response_class=Response,
    responses=only(CONTENT_TYPE_LATEST, "Prometheus text format", TEXT),
)
def metrics(request: Request) -> Response:
    """Prometheus text format (``prometheus-client``): ingest rate and lag, gaps, bridge
    backlog, storage failures and retries, protocol violations and loop faults per rig,
    sign-in failures and throttling, request latency, database round trip."""
    start = time.perf_counter()
    with request.app.state.db.engine.connect() as conn:
        conn.execute(text("SELECT 1"))
    body = exposition(time.perf_counter() - start, bridge_of(request))
    return Response(body, media_type=CONTENT_TYPE_LATEST)
