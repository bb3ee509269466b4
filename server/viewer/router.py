"""The 3D view through the server's own origin: ``/viewer/{rig_id}/`` (live) and
``/viewer/session/{session_id}/`` (replay) serve viser's page from its wheel, and the
WebSocket at the same path without the trailing slash (where viser's client connects) is
relayed to the view's loopback-only viser server. Both need a signed-in therapist, engineer
or admin (the dashboard's cookie); anonymous → 401, other roles → 403, unknown → 404."""

from __future__ import annotations

import asyncio
import contextlib
import gzip
import hashlib
import html
import logging
import socket
import time
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any
from urllib.parse import quote, urlsplit

import viser
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection
from websockets.typing import Subprotocol

from controller.protocol import Exercise
from controller.protocol.keys import check_rig_id
from server.auth.models import Role, User
from server.auth.service import require_role
from server.deps import DB, current_user
from server.errors import DomainError
from server.rigs.models import Rig
from server.sessions.models import SessionEvent, TherapySession
from server.sessions.service import load_samples
from server.viewer.hub import LiveView, Recording, ReplayView, View, ViewerHub, radii_of

log = logging.getLogger("rehab.viewer")
router = APIRouter(tags=["viewer"], include_in_schema=False)
_CLIENT = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"


#: Runs first in viser's page. viser's client shows "Software WebGL rendering detected"
#: (``BrowserWarning.tsx``) as a notification over the scene's top-left corner that stays
#: until closed; a clinic's tablet without graphics acceleration always gets it. It is taken
#: out before it is drawn (a MutationObserver's callback runs before the next paint), and the
#: dashboard that frames the view is told once, to say it small beside the view
#: (``web/src/pages/live.tsx`` ViewerFrame); opened on its own, the page says it in a line
#: in its bottom corner. The observer stops once it has seen it, or after a minute.
SOFTWARE_WEBGL_NOTE = """<script>(function () {
  var TITLE = "Software WebGL rendering detected";
  var observer = new MutationObserver(function (records) {
    for (var i = 0; i < records.length; i++) {
      var added = records[i].addedNodes;
      for (var j = 0; j < added.length; j++) {
        var node = added[j];
        if (node.nodeType !== 1) continue;
        var alerts = node.matches("[role=alert]") ? [node] : node.querySelectorAll("[role=alert]");
        for (var k = 0; k < alerts.length; k++) {
          if ((alerts[k].textContent || "").indexOf(TITLE) < 0) continue;
          alerts[k].style.setProperty("display", "none", "important");
          alerts[k].setAttribute("data-rehab-hidden", "software-webgl");
          observer.disconnect();
          tell();
          return;
        }
      }
    }
  });
  function tell() {
    if (window.parent !== window) {
      window.parent.postMessage({ rehab: "viewer-software-webgl" }, location.origin);
      return;
    }
    var note = document.createElement("div");
    note.setAttribute("data-rehab-note", "software-webgl");
    note.textContent = "Drawn in software (no graphics acceleration): it may be slow.";
    note.style.cssText = "position:fixed;right:6px;bottom:4px;z-index:1;font:12px system-ui," +
      "sans-serif;color:#4b5563;background:rgba(255,255,255,0.8);padding:1px 6px;" +
      "border-radius:4px;pointer-events:none";
    document.body.appendChild(note);
  }
  observer.observe(document.documentElement, { childList: true, subtree: true });
  setTimeout(function () { observer.disconnect(); }, 60000);
})();</script>"""


def with_software_note(page: bytes) -> bytes:
    """viser's page with :data:`SOFTWARE_WEBGL_NOTE` first in its ``<head>``."""
    head = page.index(b"<head>") + len(b"<head>")
    return page[:head] + SOFTWARE_WEBGL_NOTE.encode() + page[head:]


@lru_cache(maxsize=1)
def _page() -> tuple[bytes, bytes, str]:
    """viser's page (:func:`with_software_note`), gzipped, and its entity tag."""
    raw = with_software_note(_CLIENT.read_bytes())
    return raw, gzip.compress(raw, 6), '"' + hashlib.sha256(raw).hexdigest()[:32] + '"'


_MISSING = """<!doctype html><html lang="en"><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>rehab — no such 3D view</title>
<body style="font-family: system-ui, sans-serif; margin: 2rem; color: #111827">
<h1>No such 3D view</h1><p>{what}</p>
<p><a href="/">Back to the dashboard</a></p></body></html>"""


def hub_of(app: Any) -> ViewerHub:
    """The app's :class:`ViewerHub` (made on first use)."""
    hub = getattr(app.state, "viewer_hub", None)
    if hub is None:
        hub = app.state.viewer_hub = ViewerHub()
    return hub


# viser's page is one file whose inline script unpacks the client (eval, blob: scripts,
# WebAssembly read from data: URLs); every connection it opens stays on this origin (data:
# and blob: are in the page itself), and only the dashboard may frame it.
VIEWER_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' "
    "'wasm-unsafe-eval' blob:; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    "font-src 'self' data:; connect-src 'self' data: blob:; worker-src 'self' blob:; "
    "frame-ancestors 'self'; base-uri 'self'; form-action 'self'"
)


def _serve_page(request: Request) -> Response:
    """viser's page. The browser keeps it but asks every time (``no-cache`` + ETag: a 304
    of a few bytes), so a signed-out visitor is always sent to the sign-in instead of a
    saved page whose view the server then refuses."""
    raw, packed, etag = _page()
    headers = {
        "Cache-Control": "private, no-cache",
        "ETag": etag,
        "X-Content-Type-Options": "nosniff",
        "Content-Security-Policy": VIEWER_CSP,
    }
    if etag in request.headers.get("if-none-match", ""):
        return Response(status_code=304, headers=headers)
    if "gzip" in request.headers.get("accept-encoding", ""):
        headers["Content-Encoding"] = "gzip"
        return Response(packed, media_type="text/html; charset=utf-8", headers=headers)
    return Response(raw, media_type="text/html; charset=utf-8", headers=headers)


def _rig_known(app: Any, db: Any, rig_id: str) -> bool:
    try:
        check_rig_id(rig_id)
    except ValueError:
        return False
    bridge = app.state.bridge
    if bridge is not None and rig_id in bridge.live:
        return True
    return db.get(Rig, rig_id) is not None


def _check_rig(app: Any, db: Any, rig_id: str) -> None:
    if not _rig_known(app, db, rig_id):
        raise DomainError(404, f"no rig {rig_id!r}")


def _missing(what: str) -> HTMLResponse:
    """A page a person can read (the browser opened a link), not a problem document."""
    return HTMLResponse(
        _MISSING.format(what=html.escape(what, quote=False)),
        status_code=404,
        headers={"Content-Security-Policy": VIEWER_CSP, "Cache-Control": "no-store"},
    )


def _check_session(db: Any, session_id: str) -> TherapySession:
    row: TherapySession | None = (
        db.get(TherapySession, session_id) if len(session_id) <= 36 else None
    )
    if row is None:
        raise DomainError(404, f"no session {session_id!r}")
    return row


def _signed_in(request: Request, db: Any) -> bool:
    """Whether the page's visitor may watch: ``False`` when not signed in (the page then
    sends them to the dashboard's sign-in, which brings them back); another role is 403."""
    try:
        user = current_user(request, db, request.app.state.settings)
    except DomainError as exc:
        if exc.status == 401:
            return False
        raise
    require_role(user, Role.THERAPIST, Role.ENGINEER)
    return True


def _to_sign_in(request: Request) -> RedirectResponse:
    return RedirectResponse(f"/signin?next={quote(request.url.path)}", status_code=303)


@router.get("/viewer/session/{session_id}/")
def session_page(session_id: str, request: Request, db: DB) -> Response:
    """The replay of a stored session (viser's page); not signed in → the sign-in page."""
    if not _signed_in(request, db):
        return _to_sign_in(request)
    try:
        _check_session(db, session_id)
    except DomainError:
        return _missing(f"There is no stored session {session_id!r} to replay.")
    return _serve_page(request)


@router.get("/viewer/session/{session_id}")
def session_page_slash(session_id: str) -> RedirectResponse:
    return RedirectResponse(f"/viewer/session/{quote(session_id)}/", status_code=307)


@router.get("/viewer/{rig_id}/")
def rig_page(rig_id: str, request: Request, db: DB) -> Response:
    """The live 3D view of a rig (viser's page); not signed in → the sign-in page."""
    if not _signed_in(request, db):
        return _to_sign_in(request)
    if not _rig_known(request.app, db, rig_id):
        return _missing(f"There is no rig {rig_id!r}: the Rigs page lists the clinic's rigs.")
    return _serve_page(request)


@router.get("/viewer/{rig_id}")
def rig_page_slash(rig_id: str) -> RedirectResponse:
    return RedirectResponse(f"/viewer/{quote(rig_id)}/", status_code=307)


# ---------------------------------------------------------------------- websocket relay


def _authorise(conn: HTTPConnection, check: Any) -> tuple[int, str]:
    """``(0, "")`` if the connection's user may watch and ``check(db)`` passes, else a close
    code (4401 not signed in, 4403 role or another site's page, 4404 unknown) and the
    reason."""
    origin = conn.headers.get("origin")
    if origin is not None and urlsplit(origin).netloc != conn.headers.get("host", ""):
        # a page of another site opening the view with the user's cookie (cross-site
        # WebSocket hijacking): browsers always send Origin, so only the dashboard's passes
        return 4403, "the view opens from the dashboard's own origin only"
    scope = dict(conn.scope)
    scope["type"], scope["method"] = "http", "GET"
    request = Request(scope)
    units = conn.app.state.db.unit_of_work()
    db = next(units)
    try:
        user: User = current_user(request, db, conn.app.state.settings)
        require_role(user, Role.THERAPIST, Role.ENGINEER)
        check(db)
        return 0, ""
    except DomainError as exc:
        return 4000 + exc.status, exc.message
    finally:
        units.close()


#: Bytes the relay lets wait between viser and the browser (kernel receive buffer of the
#: upstream socket; the kernel doubles it). A small window keeps stale scene updates out of
#: the relay: while the browser is slow to read, viser holds them, and its buffer keeps only
#: the newest update of each node.
UPSTREAM_WINDOW = 16 * 1024


async def _upstream_socket(port: int) -> socket.socket:
    """A connected loopback socket to viser with a small receive window (Nagle off)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UPSTREAM_WINDOW)  # before connect
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)
    try:
        await asyncio.wait_for(
            asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", port)), 10
        )
    except BaseException:
        sock.close()
        raise
    return sock


async def _relay(ws: WebSocket, view: View) -> None:
    """Pump frames both ways between the browser and the view's viser server. Towards the
    browser one frame at a time: a frame is read from viser only once the previous one is
    handed to the browser's connection (no queue in between, ``max_queue=1``)."""
    offered = [Subprotocol(p) for p in ws.scope.get("subprotocols", [])]
    async with websockets.connect(
        f"ws://127.0.0.1:{view.port}/",
        sock=await _upstream_socket(view.port),
        subprotocols=offered or None,
        max_size=None,
        max_queue=1,
        compression=None,
        open_timeout=10,
        ping_interval=None,
    ) as upstream:
        await ws.accept(subprotocol=upstream.subprotocol)

        async def down() -> None:
            tap = view.tap
            async for message in upstream:
                if isinstance(message, bytes):
                    await ws.send_bytes(message)
                else:
                    await ws.send_text(message)
                if tap is not None:  # benchmarks: when each frame was handed to the browser
                    tap.append((time.time(), message))

        async def up() -> None:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    return
                if message.get("bytes") is not None:
                    await upstream.send(message["bytes"])
                elif message.get("text") is not None:
                    await upstream.send(message["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
    with contextlib.suppress(RuntimeError, WebSocketDisconnect):  # the browser left first
        await ws.close()


async def _watch(ws: WebSocket, check: Any, key: str, make: Any) -> None:
    code, reason = await run_in_threadpool(_authorise, ws, check)
    if code:
        await ws.close(code=code, reason=reason[:120])
        return
    hub = hub_of(ws.app)
    try:
        view = await run_in_threadpool(hub.acquire, key, make)
    except RuntimeError as exc:  # the app is shutting down
        await ws.close(code=1012, reason=str(exc))
        return
    try:
        await _relay(ws, view)
    except (websockets.exceptions.WebSocketException, OSError) as exc:
        log.info("viewer relay for %s ended: %s", key, exc)
    finally:
        hub.release(view)


@router.websocket("/viewer/session/{session_id}")
async def session_socket(ws: WebSocket, session_id: str) -> None:
    app = ws.app

    def check(db: Any) -> None:
        _check_session(db, session_id)

    def make() -> View:
        return ReplayView(load_recording(app, session_id))

    await _watch(ws, check, f"session:{session_id}", make)


@router.websocket("/viewer/{rig_id}")
async def rig_socket(ws: WebSocket, rig_id: str) -> None:
    app = ws.app

    def check(db: Any) -> None:
        _check_rig(app, db, rig_id)

    def make() -> View:
        return LiveView(rig_id, app.state.bridge, probe=hub_of(app).probe)

    await _watch(ws, check, f"rig:{rig_id}", make)


def load_recording(app: Any, session_id: str) -> Recording:
    """A stored session's samples and the radii in force over it."""
    with app.state.db.sessions() as db:
        row = db.get(TherapySession, session_id)
        if row is None:
            raise DomainError(404, f"no session {session_id!r}")
        samples = load_samples(db, session_id)
        params = dict(row.params or {})
        first = int(row.first_seq or 0)
        changes = [(first, radii_of(params))]
        events = db.scalars(
            select(SessionEvent)
            .where(SessionEvent.session_id == session_id, SessionEvent.kind == "config_applied")
            .order_by(SessionEvent.seq)
        )
        for event in events:
            applied = event.snapshot.get("params") if isinstance(event.snapshot, dict) else None
            if isinstance(applied, dict):
                params = {**params, **applied}
                changes.append((int(event.seq), radii_of(params)))
        try:
            exercise = Exercise.model_validate(row.exercise or {})
        except ValueError:
            exercise = Exercise()
        rig = db.get(Rig, row.rig_id)
        stored = rig.health.get("geometry") if rig is not None and rig.health else None
        gantry = _gantry_of(app, row.rig_id, stored if isinstance(stored, dict) else None)
        return Recording(session_id, row.rig_id, exercise, samples, changes, gantry=gantry)


def _gantry_of(
    app: Any, rig_id: str, stored: dict[str, Any] | None = None
) -> tuple[float, float, float, float] | None:
    """The reach of the rig if it is an xy gantry: by its status while the bridge has heard
    it, else by what the bridge last recorded of it (``Rig.health["geometry"]``: the rig's
    kinematics and reach, kept across restarts)."""
    from server.rigs.router import geometry_of

    bridge = getattr(app.state, "bridge", None)
    live = bridge.live.get(rig_id) if bridge is not None else None
    status: Any = live.status if live is not None and live.status else None
    if status is None and stored is not None:
        workspace = stored.get("workspace")
        status = SimpleNamespace(
            kinematics=stored.get("kinematics", "two-link"),
            workspace=tuple(workspace) if isinstance(workspace, list) else None,
            arm=None,
        )
    box = geometry_of(status).workspace_m if status is not None else None
    return None if box is None else (box.x_lo_m, box.x_hi_m, box.y_lo_m, box.y_hi_m)


def live_view(app: Any, rig_id: str) -> LiveView | None:
    """The running live view of a rig, if someone watches it (for tests and benchmarks)."""
    return hub_of(app).live(rig_id)
