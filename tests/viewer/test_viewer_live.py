"""The 3D view's server side with a simulated rig streaming over real Zenoh and the real
server under uvicorn: the tubes in the scene have the radii in force before, during and
after an ``a_h`` change; access needs a signed-in staff member; the viser server binds to
loopback, starts with the first viewer and stops after the last; replay of a session."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import viser
import websockets

from controller.law import radii
from controller.protocol import RegionParams
from controller.protocol.telemetry import FLAG_CONFIG_RAMP
from server.viewer.router import hub_of, live_view
from tests.viewer.stack import Stack, stack
from tests.waiting import wait_for

pytestmark = pytest.mark.slow
PROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with stack(tmp_path_factory.mktemp("viewer-live")) as s:
        hub_of(s.app).linger_s = 0.5
        yield s


def _ws_url(s: Stack, path: str) -> str:
    return s.url.replace("http://", "ws://") + path


async def _watch(url: str, cookie: str | None, seconds: float, origin: str = "") -> int:
    """Messages received over ``seconds`` from the viewer's WebSocket."""
    headers = {"Cookie": cookie} if cookie else {}
    if origin:
        headers["Origin"] = origin
    async with websockets.connect(
        url, additional_headers=headers, subprotocols=[websockets.Subprotocol(PROTOCOL)]
    ) as ws:
        n, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                await asyncio.wait_for(ws.recv(), 0.5)
                n += 1
            except TimeoutError:
                pass
        return n


def _camera_message() -> bytes:
    """What a browser sends first: its camera (viser's wire format, msgpack)."""
    import msgspec
    from viser._messages import ViewerCameraMessage

    message = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.0, 0.0, 0.75),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.42, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(message.as_serializable_dict())


class Watcher:
    """A browser-like viewer kept connected on a background event loop."""

    def __init__(self, url: str, cookie: str) -> None:
        import threading

        self.stop = False
        self.messages = 0
        self.closed_by_server = False
        self._thread = threading.Thread(target=asyncio.run, args=(self._run(url, cookie),))
        self._thread.start()

    async def _run(self, url: str, cookie: str) -> None:
        async with websockets.connect(
            url,
            additional_headers={"Cookie": cookie},
            subprotocols=[websockets.Subprotocol(PROTOCOL)],
            max_size=None,
        ) as ws:
            await ws.send(_camera_message())  # viser counts a client once it has a camera
            while not self.stop:
                try:
                    await asyncio.wait_for(ws.recv(), 0.2)
                    self.messages += 1
                except TimeoutError:
                    pass
                except websockets.exceptions.ConnectionClosed:  # the server shut down
                    self.closed_by_server = True
                    return

    def close(self) -> None:
        self.stop = True
        self._thread.join(timeout=10.0)


def _radii_in_force(s: Stack) -> tuple[float, float, float]:
    r = radii(s.rigs["rig-v"].core.params)
    return (r.a_h, r.a_r, r.a_t)


def _scene_matches(view: Any, expected: tuple[float, float, float]) -> bool:
    drawn = view.scene.tube_radii()
    want = dict(zip(("H-DR", "R-DR", "S-SR"), expected, strict=True))
    for name, r in want.items():
        got = drawn[name]
        if r == 0.0:
            if got is not None:
                return False
        elif got is None or abs(got - r) > 1e-6:
            return False
    return True


def test_tubes_follow_a_h_before_during_and_after_a_change(live: Stack) -> None:
    with live.sign_in("tina") as client:
        session = live.start_session(client, "P-L01", "Ada")
    watcher = Watcher(_ws_url(live, "/viewer/rig-v"), live.cookie_header("tina"))
    try:
        view = wait_for(lambda: live_view(live.app, "rig-v"))
        before = _radii_in_force(live)
        wait_for(lambda: _scene_matches(view, before))
        bridge = live.app.state.bridge
        new_a_h = before[0] + 0.01
        ack = bridge.configure("rig-v", params=RegionParams(a_h=new_a_h), ramp_s=4.0)
        assert ack.accepted, ack.reason
        after = _radii_in_force(live)
        assert after[0] == pytest.approx(new_a_h) and after != before
        # During the ramp (the rig says so in the state it publishes), the tubes already
        # have the radii in force.
        seen_during = wait_for(
            lambda: (
                view.latest is not None
                and view.latest.flags & FLAG_CONFIG_RAMP
                and _scene_matches(view, after)
            ),
            timeout=4.0,
            every=0.02,
        )
        assert seen_during
        wait_for(lambda: view.latest is not None and not view.latest.flags & FLAG_CONFIG_RAMP)
        assert _scene_matches(view, after)
        builds = view.scene.tube_builds
        time.sleep(1.0)
        assert view.scene.tube_builds == builds  # no rebuild without a change
        # a_h = 0: no H-DR tube
        ack = bridge.configure("rig-v", params=RegionParams(a_h=0.0), ramp_s=1.0)
        assert ack.accepted, ack.reason
        wait_for(lambda: _scene_matches(view, _radii_in_force(live)))
        assert view.scene.tube_radii()["H-DR"] is None
        # the panel: rig, session, region, distance, forces, loop; no patient name
        text = view.scene._panel.content
        assert "rig-v" in text and session in text and " cm" in text and " N" in text
        assert "Ada" not in text
    finally:
        watcher.close()
        with live.sign_in("tina") as client:
            client.post(f"/api/sessions/{session}/stop", json={"reason": "done"})


def test_the_viewer_starts_with_its_first_viewer_and_stops_after_the_last(live: Stack) -> None:
    wait_for(lambda: live_view(live.app, "rig-v") is None)
    cookie = live.cookie_header("eddie")  # an engineer may watch
    first = Watcher(_ws_url(live, "/viewer/rig-v"), cookie)
    second = Watcher(_ws_url(live, "/viewer/rig-v"), cookie)
    try:
        view = wait_for(lambda: live_view(live.app, "rig-v"))
        wait_for(lambda: view.viewers == 2 and first.messages > 10 and second.messages > 10)
        assert view.server.get_host() == "127.0.0.1"
        port = view.port
        first.close()
        time.sleep(1.0)
        assert live_view(live.app, "rig-v") is view  # one viewer left
    finally:
        second.close()
    wait_for(lambda: live_view(live.app, "rig-v") is None)

    wait_for(lambda: _closed(port), 10.0)  # the viser server is gone


def test_idle_rig_shows_its_arm(live: Stack) -> None:
    watcher = Watcher(_ws_url(live, "/viewer/rig-v"), live.cookie_header("tina"))
    try:
        view = wait_for(lambda: live_view(live.app, "rig-v"))
        wait_for(lambda: view.scene.samples_shown > 5)
        assert view.latest is not None and view.latest.state == "idle"
        assert view.scene.arm == (0.4, 0.4)
    finally:
        watcher.close()


def test_anonymous_and_unknown_are_refused(live: Stack) -> None:
    # Not signed in: the page sends the browser to the dashboard's sign-in, which brings it
    # back; nothing of the view (not even whether the rig exists) is served.
    for path in ("/viewer/rig-v/", "/viewer/session/x/", "/viewer/no-such-rig/"):
        page = httpx.get(live.url + path)
        assert page.status_code == 303, path
        assert page.headers["location"] == "/signin?next=" + path
    slash = httpx.get(live.url + "/viewer/rig-v")
    assert slash.status_code == 307 and slash.headers["location"] == "/viewer/rig-v/"
    with live.sign_in("tina") as client:
        for path, words in (
            ("/viewer/no-such-rig/", "There is no rig 'no-such-rig'"),
            ("/viewer/session/no-such-session/", "no stored session 'no-such-session'"),
        ):
            missing = client.get(path)
            assert missing.status_code == 404 and "text/html" in missing.headers["content-type"]
            assert words in missing.text and 'href="/"' in missing.text
        page = client.get("/viewer/rig-v/")
        assert page.status_code == 200 and "<html" in page.text.lower()
        csp = page.headers["content-security-policy"]
        assert "connect-src 'self'" in csp and "frame-ancestors 'self'" in csp
        # Kept by the browser but asked for every time: a 304 while signed in ...
        assert "no-cache" in page.headers["cache-control"]
        tag = page.headers["etag"]
        again = client.get("/viewer/rig-v/", headers={"If-None-Match": tag})
        assert again.status_code == 304 and not again.content
    # ... and the sign-in once signed out, never the saved page (whose view would be refused)
    stale = httpx.get(live.url + "/viewer/rig-v/", headers={"If-None-Match": tag})
    assert stale.status_code == 303 and stale.headers["location"].startswith("/signin?next=")
    for cookie in (None, "rehab_session=forged"):
        with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
            asyncio.run(_watch(_ws_url(live, "/viewer/rig-v"), cookie, 0.5))
        assert refused.value.response.status_code == 403
    with pytest.raises(websockets.exceptions.InvalidStatus):
        asyncio.run(_watch(_ws_url(live, "/viewer/no-such-rig"), live.cookie_header("tina"), 0.5))
    # Another site's page, with the signed-in user's cookie, is refused; the dashboard's own
    # origin is not.
    tina = live.cookie_header("tina")
    with pytest.raises(websockets.exceptions.InvalidStatus) as foreign:
        asyncio.run(_watch(_ws_url(live, "/viewer/rig-v"), tina, 0.5, "http://evil.example"))
    assert foreign.value.response.status_code == 403
    assert asyncio.run(_watch(_ws_url(live, "/viewer/rig-v"), tina, 2.0, live.url)) > 0
    assert live_view(live.app, "no-such-rig") is None


def test_a_stored_session_replays(live: Stack, tmp_path: Path) -> None:
    with live.sign_in("tina") as client:
        session = live.start_session(client, "P-R01", "Bo", stage=2)
        time.sleep(2.5)
        client.post(f"/api/sessions/{session}/stop", json={"reason": "done"})
        wait_for(lambda: client.get(f"/api/sessions/{session}").json().get("metrics") is not None)
        expected = tuple(
            radii(live.rigs["rig-v"].core.params).__dict__[k] for k in ("a_h", "a_r", "a_t")
        )
    watcher = Watcher(_ws_url(live, f"/viewer/session/{session}"), live.cookie_header("tina"))
    try:
        view = wait_for(lambda: hub_of(live.app).views.get(f"session:{session}"))
        playback = wait_for(lambda: next(iter(view.playbacks.values()), None))
        wait_for(lambda: playback.scene.samples_shown > 10)
        assert view.rec.duration > 2.0 and view.rec.arm == pytest.approx((0.4, 0.4), abs=1e-3)
        assert _scene_matches(playback, expected)
        playback._toggle(None)  # pause
        shown = playback.scene.samples_shown
        time.sleep(0.5)
        assert playback.scene.samples_shown == shown
        playback.time.value = 1.0  # the slider moves the scene (as a browser would)
        playback._seek(None)
        wait_for(lambda: playback.scene.samples_shown > shown)
    finally:
        watcher.close()


def test_the_app_shutdown_stops_every_viser_server_and_thread(tmp_path: Path) -> None:
    """Live and replay views, one with a viewer still connected, one whose viewer left (its
    reaper pending): after the app's shutdown no viser port listens, no view thread lives."""
    with stack(tmp_path) as s:
        hub = hub_of(s.app)
        hub.linger_s = 3600.0  # only the shutdown may stop them
        with s.sign_in("tina") as client:
            session = s.start_session(client, "P-S01", "Cy")
            client.post(f"/api/sessions/{session}/stop", json={"reason": "done"})
        cookie = s.cookie_header("tina")
        live = Watcher(_ws_url(s, "/viewer/rig-v"), cookie)
        replay = Watcher(_ws_url(s, f"/viewer/session/{session}"), cookie)
        try:
            views = wait_for(lambda: len(hub.views) == 2 and list(hub.views.values()), 60.0)
            wait_for(lambda: live.messages > 5 and replay.messages > 5, 60.0)
        finally:
            replay.close()
        wait_for(lambda: sum(v.viewers for v in views) == 1)
        # the playback of the viewer that left may be ending this very moment: the threads
        # the shutdown must stop are the ones alive now
        threads = [t for t in hub.threads() if t.is_alive()]
        ports = [v.port for v in views]
        assert {t.name for t in threads} >= {"viewer-rig-v", "viewer-reaper"}
        assert all(not _closed(port) for port in ports)
    # the stack is gone: uvicorn ran the app's shutdown
    live.close()
    assert live.closed_by_server
    assert [t.name for t in threads if t.is_alive()] == []
    assert all(_closed(port) for port in ports)
    assert hub.views == {} and hub.closed


def _closed(port: int) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) != 0
