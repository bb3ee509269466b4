"""Every router of the API, registered in one place: a domain that cannot be imported stops
the server at start with the import's own error (the API never loses a domain silently)."""

from __future__ import annotations

from fastapi import APIRouter, FastAPI

from server.audit.router import router as audit
from server.auth.router import router as auth
from server.display.router import router as display
from server.insight.router import router as insight
from server.ops.router import router as ops
from server.patients.router import router as patients
from server.rigs.router import router as rigs
from server.sessions.router import router as sessions
from server.stages.router import router as stages
from server.viewer.router import router as viewer

#: The API's routers in the order they are registered (a path both would match goes to the
#: first): sign-in and audit, operations, then the domains.
ROUTERS: tuple[APIRouter, ...] = (
    auth,
    audit,
    ops,
    stages,
    patients,
    rigs,
    sessions,
    viewer,
    insight,
    display,
)


def include_all(app: FastAPI) -> None:
    for router in ROUTERS:
        app.include_router(router)
