"""Which methods a path supports, for ``405 Method Not Allowed`` and its ``Allow`` header.

Starlette answers a wrong method with the ``Allow`` of the *first* route whose path matches,
and the dashboard's single-page-app fallback (``GET`` :data:`CATCH_ALL`, ``server.web``)
matches every path. So ``OPTIONS /api/patients`` said ``Allow: GET`` (not POST),
``GET /api/auth/login`` was the fallback's 404, and ``POST /api/unknown`` a 405 naming the
fallback's GET. :func:`allowed_methods` takes every route whose path matches, except the
fallback: a path only the fallback matches does not exist (404); any other path answers a
method it lacks with 405 and the methods of all its routes.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

from starlette.routing import BaseRoute, Route, compile_path

from server.errors import DomainError

#: The dashboard's fallback route: it answers a GET of every path the API does not hold.
CATCH_ALL = "/{rel:path}"


def _routes(routes: Iterable[BaseRoute], prefix: str = "") -> Iterator[tuple[str, Route]]:
    """Every plain route with its full path template. FastAPI 0.168 keeps an included router
    as one ``_IncludedRouter`` entry (its ``original_router`` and ``include_context.prefix``);
    the contract tests' fuzz (ST204, ST205) fails if that ever changes under us."""
    for route in routes:
        included = getattr(route, "original_router", None)
        if included is not None:
            context = getattr(route, "include_context", None)
            yield from _routes(included.routes, prefix + getattr(context, "prefix", ""))
        elif isinstance(route, Route):
            yield prefix + route.path, route


def allowed_methods(routes: Iterable[BaseRoute], path: str) -> list[str]:
    """The methods of every route (but the fallback) that matches ``path``, sorted; empty when
    no route does. ``HEAD`` comes with ``GET`` (Starlette answers it)."""
    methods: set[str] = set()
    for template, route in _routes(routes):
        if template != CATCH_ALL and route.methods:
            regex = route.path_regex if template == route.path else compile_path(template)[0]
            if regex.match(path):
                methods |= route.methods
    return sorted(methods)


def method_not_allowed(routes: Iterable[BaseRoute], path: str, method: str) -> DomainError:
    """The refusal of ``method`` on ``path``: 405 with ``Allow``, or 404 when no route
    (but the fallback) has the path."""
    methods = allowed_methods(routes, path)
    if not methods:
        return DomainError(404, f"no such resource: {path}")
    return DomainError(
        405,
        f"{method} is not allowed here; allowed: {', '.join(methods)}",
        headers={"Allow": ", ".join(methods)},
    )
