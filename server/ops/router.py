"""Health, readiness and Prometheus metrics."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request
from fastapi.responses import PlainTextResponse
from sqlalchemy import text

from server.errors import DomainError

router = APIRouter(tags=["operations"])


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """The process answers."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(request: Request) -> dict[str, object]:
    """The database answers and, when enabled, the Zenoh bridge is open."""
    start = time.perf_counter()
    try:
        with request.app.state.db.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    except Exception as exc:
        raise DomainError(503, f"database unavailable: {type(exc).__name__}") from exc
    bridge = request.app.state.bridge
    if request.app.state.settings.zenoh_enabled and (bridge is None or not bridge.running):
        raise DomainError(503, "zenoh bridge not running")
    return {"status": "ready", "database_ms": (time.perf_counter() - start) * 1000}


@router.get("/metrics", response_class=PlainTextResponse)
def metrics(request: Request) -> str:
    """Prometheus text format: ingest rate, lag, gaps, malformed messages, DB latency."""
    start = time.perf_counter()
    with request.app.state.db.engine.connect() as conn:
        conn.execute(text("SELECT 1"))
    db_seconds = time.perf_counter() - start
    lines = [
        "# HELP rehab_db_latency_seconds Round trip of SELECT 1.",
        "# TYPE rehab_db_latency_seconds gauge",
        f"rehab_db_latency_seconds {db_seconds:.6f}",
    ]
    bridge = request.app.state.bridge
    if bridge is not None:
        lines.extend(bridge.prometheus_lines())
    return "\n".join(lines) + "\n"
