"""The patient's screen (/display/{rig_id}) in headless Chromium at a TV's 1920×1080 and a
tablet's 1024×768, with the simulated rig streaming through the real server: opened from the
live page, paired by link or by code in a browser with no sign-in; the hand moves between two
screenshots, the free band's corridor colour is on screen, a lost connection says
"Reconnecting" and hides the hand, a safety stop says "Paused — relax your arm", the end
shows a summary, unpairing empties the screen; the display's capability refuses patient
data and commands from the page itself."""

from __future__ import annotations

import re
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from PIL import Image
from playwright.sync_api import Browser, BrowserContext, Page, ViewportSize, expect

from controller.law import REGION_COLOURS
from tests.runtime.conftest import free_port
from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, shot, sign_in, wait_until, watch_origin

TV: ViewportSize = {"width": 1920, "height": 1080}
TABLET_LANDSCAPE: ViewportSize = {"width": 1024, "height": 768}
WEB = Path(__file__).parents[2] / "web" / "src"
EXERCISE = {"kind": "circle", "center": [0.0, 0.45], "size": [0.1, 0.1], "period": 8.0,
            "repetitions": 30}  # fmt: skip


@contextmanager
def _api(stack: Stack) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=stack.base, timeout=10.0) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        r.raise_for_status()
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _session(stack: Stack) -> dict[str, Any]:
    """Ada Live's session of 30 repetitions, started on rig-web."""
    with _api(stack) as client:
        stages = client.get("/api/stages").json()
        r = client.post("/api/patients", json={"code": "L-001", "name": "Ada Live",
                                               "stage_id": stages[3]["id"]})  # fmt: skip
        assert r.status_code == 201, r.text
        wait_until(lambda: [x for x in client.get("/api/rigs").json() if x["online"]])
        r = client.post("/api/sessions", json={"patient_id": r.json()["id"], "rig_id": "rig-web",
                                               "exercise": EXERCISE})  # fmt: skip
        assert r.status_code == 201, r.text
        created: dict[str, Any] = r.json()
        return created


class Relay:
    """A TCP relay between the screen's browser and the server: ``cut()`` closes every
    connection through it and refuses new ones (a lost network), ``mend()`` listens again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = free_port()
        self.conns: list[socket.socket] = []
        self.lock = threading.Lock()
        self.listener: socket.socket | None = None
        self.mend()

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def mend(self) -> None:
        listener = socket.socket()
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", self.port))
        listener.listen(16)
        self.listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def cut(self) -> None:
        assert self.listener is not None
        # (shutdown first: close alone leaves a blocked accept() listening on Linux)
        with suppress(OSError):
            self.listener.shutdown(socket.SHUT_RDWR)
        self.listener.close()
        with self.lock:
            for c in self.conns:
                with suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self.conns.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(self.target)
            with self.lock:
                self.conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass
        finally:
            for s in (a, b):
                with suppress(OSError):
                    s.close()


def _palette() -> tuple[list[str], str, float]:
    """The regions' colours (``controller.law.REGION_COLOURS``, generated into the dashboard),
    the screen's background and the corridor's mix."""
    draw = (WEB / "display" / "draw.ts").read_text()
    background = re.search(r'BACKGROUND = "(#[0-9a-f]{6})"', draw)
    mix = re.search(r"CORRIDOR_MIX = ([0-9.]+)", draw)
    assert background and mix
    return list(REGION_COLOURS), background.group(1), float(mix.group(1))


def _rgb(h: str) -> tuple[int, int, int]:
    return (int(h[1:3], 16), int(h[3:5], 16), int(h[5:7], 16))


def _probe(page: Page) -> dict[str, Any]:
    value: dict[str, Any] = page.evaluate(
        "() => { const d = window.__display; return d ? { cursor: d.cursor, mode: d.mode, "
        "frames: d.frames, corridor: d.corridor, work: d.work.slice(-300) } : {} }"
    )
    return value


def _pixels(img: Image.Image) -> np.ndarray:
    return np.asarray(img.convert("RGB"), dtype=np.int16)


def _hand_at(img: Image.Image, colours: list[tuple[int, int, int]]) -> tuple[float, float] | None:
    """The centre of the hand's dot in a screenshot: the pixels of exactly a region colour
    (the corridor is that colour mixed with the background), above the cue's line."""
    px = _pixels(img)
    px = px[: int(px.shape[0] * 0.85)]
    hit = np.zeros(px.shape[:2], dtype=bool)
    for c in colours:
        hit |= np.abs(px - np.array(c)).sum(axis=2) < 12
    ys, xs = np.nonzero(hit)
    if len(xs) < 150:
        return None
    return (float(xs.mean()), float(ys.mean()))


def _count(img: Image.Image, colour: tuple[int, int, int]) -> int:
    return int((np.abs(_pixels(img) - np.array(colour)).sum(axis=2) < 6).sum())


def _moving_hand(page: Page, name: str) -> None:
    """Two screenshots with the hand (in its region's colour) at two different places, and
    the corridor's colour — the free band's, mixed with the background — on screen."""
    palette, background, mix = _palette()
    corridor = tuple(
        round(b + (g - b) * mix) for b, g in zip(_rgb(background), _rgb(palette[0]), strict=True)
    )
    assert _probe(page)["corridor"] == ",".join(map(str, corridor))
    hands = [_rgb(palette[0]), _rgb(palette[1])]  # H-DR green, R-DR amber
    wait_until(lambda: _probe(page).get("cursor"), timeout=30.0)

    def with_hand(label: str) -> tuple[Image.Image, tuple[float, float]] | None:
        img = Image.open(shot(page, f"{name}-{label}", full=False))
        at = _hand_at(img, hands)
        return (img, at) if at is not None else None

    one, hand_one = wait_until(lambda: with_hand("1"), timeout=30.0)
    # A second screenshot with the hand elsewhere (the hand is in both, at two places).
    two, _hand_two = wait_until(
        lambda: (
            (r := with_hand("2"))
            and abs(r[1][0] - hand_one[0]) + abs(r[1][1] - hand_one[1]) > 20
            and r
        ),
        timeout=30.0,
    )
    assert two is not None
    assert _count(one, corridor) > 2000  # type: ignore[arg-type]
    work = sorted(_probe(page)["work"])
    print(f"{name}: the view's own work per frame p50 {work[len(work) // 2]:.2f} ms, "
          f"p95 {work[int(len(work) * 0.95)]:.2f} ms over {len(work)} frames")  # fmt: skip


def _screen(browser: Browser, size: ViewportSize) -> tuple[BrowserContext, Page]:
    """A browser with no sign-in (the patient's own screen)."""
    context = browser.new_context(viewport=size, locale="en-GB", device_scale_factor=1)
    page = context.new_page()
    page.set_default_timeout(30_000)
    return context, page


_FORBIDDEN = """async ([token, sid, pid]) => {
  const h = { "X-Display-Capability": token, "Content-Type": "application/json" };
  const out = {};
  const ask = async (m, p, b) => {
    const r = await fetch(p, { method: m, headers: h, body: b ? JSON.stringify(b) : undefined });
    out[m + " " + p] = r.status;
  };
  await ask("GET", "/api/patients");
  await ask("GET", `/api/patients/${pid}`);
  await ask("GET", `/api/sessions/${sid}`);
  await ask("GET", `/api/sessions/${sid}/live`);
  await ask("POST", `/api/sessions/${sid}/stop`, { reason: "screen" });
  await ask("POST", "/api/rigs/rig-web/estop", { reason: "screen" });
  await ask("PATCH", `/api/patients/${pid}`, { a_h: 0.05, reason: "screen" });
  await ask("DELETE", "/api/display/rig-web/pair");
  const own = await fetch("/api/display/rig-web/stream", { headers: h });
  out["own stream"] = own.status;
  own.body?.cancel();
  return out;
}"""


def test_the_tv_screen_from_the_live_page_link(
    rig_stack: Stack, tab: Page, chromium_browser: Browser
) -> None:
    stack = rig_stack
    session = _session(stack)
    sign_in(tab, stack.base, path=f"/sessions/{session['id']}/live")
    with tab.context.expect_page() as opened:
        tab.get_by_test_id("open-patient-screen").click()
    popup = opened.value
    popup.wait_for_url(re.compile(r"/display/rig-web$"))  # the capability left the address
    expect(popup.get_by_test_id("display")).to_be_visible()
    token = popup.evaluate("localStorage.getItem('rehab.display.rig-web')")
    assert token and "." in token
    popup.close()
    expect(tab.get_by_test_id("patient-screen-code")).to_contain_text("/display")

    # The TV: the same link in a browser where nobody signed in.
    # (through a relay: a real connection that the test can cut)
    relay = Relay(("127.0.0.1", int(stack.base.rsplit(":", 1)[1])))
    context, screen = _screen(chromium_browser, TV)
    try:
        offsite = watch_origin(screen, relay.base)
        asked: list[str] = []
        screen.on("request", lambda r: asked.append(r.url))
        screen.goto(f"{relay.base}/display/rig-web#cap={token}")
        expect(screen.get_by_test_id("display-name")).to_have_text("Hello, Ada")
        expect(screen.get_by_test_id("display-reps")).to_contain_text("of 30")
        expect(screen.get_by_test_id("display-time")).to_contain_text("Time left")
        _moving_hand(screen, "display-tv")
        text = screen.locator("body").inner_text()
        assert "Live" not in text and "L-001" not in text  # the first name only

        # A lost connection: "Reconnecting", the hand hidden (never frozen), then back.
        relay.cut()
        expect(screen.get_by_test_id("display-reconnecting")).to_be_visible()
        assert _probe(screen)["cursor"] is None
        # It stays so while the connection is down (not only a flash before a retry).
        modes = []
        for _ in range(20):
            modes.append(_probe(screen)["mode"])
            screen.wait_for_timeout(100)
        assert set(modes) == {"reconnecting"}, modes
        shot(screen, "display-tv-reconnecting", full=False)
        expect(screen.get_by_test_id("display-reconnecting")).to_be_visible()
        relay.mend()
        wait_until(lambda: _probe(screen).get("cursor"), timeout=30.0)
        expect(screen.get_by_test_id("display-reconnecting")).to_have_count(0)

        # The session ends: a short summary, no name.
        with _api(stack) as client:
            r = client.post(f"/api/sessions/{session['id']}/stop", json={"reason": "test"})
            assert r.status_code == 200, r.text
        summary = screen.get_by_test_id("display-summary")
        expect(summary).to_contain_text("Time in the green band")
        expect(summary).to_contain_text("Repetitions")
        expect(screen.get_by_test_id("display-name")).to_have_text("")
        assert _probe(screen)["cursor"] is None
        shot(screen, "display-tv-summary", full=False)

        # The therapist unpairs: the screen shows nothing of the session any more.
        tab.get_by_test_id("unpair-patient-screen").click()
        expect(tab.get_by_test_id("patient-screen-note")).to_contain_text("Unpaired")
        expect(screen.get_by_test_id("display-refused")).to_contain_text("unpaired")
        expect(screen.get_by_test_id("display-summary")).to_have_count(0)
        shot(screen, "display-tv-unpaired", full=False)
        assert offsite == []
        api = [u for u in asked if "/api/" in u]
        assert api and all("/api/display/" in u for u in api), api
    finally:
        context.close()
        relay.cut()
    with _api(stack) as client:
        actions = [a["action"] for a in client.get("/api/audit").json()]
    assert "display.pair" in actions and "display.unpair" in actions


def test_the_tablet_screen_paired_by_code_pauses_on_a_safety_stop(
    rig_stack: Stack, tab: Page, chromium_browser: Browser
) -> None:
    stack = rig_stack
    session = _session(stack)
    sign_in(tab, stack.base, path=f"/sessions/{session['id']}/live")
    with tab.context.expect_page() as opened:
        tab.get_by_test_id("open-patient-screen").click()
    opened.value.close()
    code_text = tab.get_by_test_id("patient-screen-code").inner_text()
    code = re.search(r"\b([A-Z0-9]{4}-[A-Z0-9]{4})\b", code_text)
    assert code, code_text
    shot(tab, "display-live-page-pairing")

    context, screen = _screen(chromium_browser, TABLET_LANDSCAPE)
    try:
        screen.goto(stack.url("/display"))
        screen.get_by_test_id("display-code").fill(code.group(1).lower())
        shot(screen, "display-tablet-code", full=False)
        screen.get_by_test_id("display-code-send").click()
        screen.wait_for_url(re.compile(r"/display/rig-web$"))
        expect(screen.get_by_test_id("display-name")).to_have_text("Hello, Ada")
        _moving_hand(screen, "display-tablet")

        # From the screen's own page its capability reads no patient data and sends no
        # command (no cookie here: nobody signed in); its own stream answers (canary).
        token = screen.evaluate("localStorage.getItem('rehab.display.rig-web')")
        answers = screen.evaluate(_FORBIDDEN, [token, session["id"], session["patient_id"]])
        assert answers.pop("own stream") == 200
        assert set(answers.values()) == {401}, answers
        assert stack.rig is not None

        # A safety stop (the rig's emergency stop, through the server): a calm pause.
        with _api(stack) as client:
            r = client.post("/api/rigs/rig-web/estop", json={"reason": "test"})
            assert r.status_code == 200, r.text
        paused = screen.get_by_test_id("display-paused")
        expect(paused).to_contain_text("Paused — relax your arm")
        # ... and it stays paused (a 5 Hz status still saying "running" once flickered it
        # away between the stopped samples): every one of 30 looks over 1.5 s is paused.
        modes = []
        for _ in range(30):
            modes.append(_probe(screen)["mode"])
            screen.wait_for_timeout(50)
        assert set(modes) == {"paused"}, modes
        assert _probe(screen)["cursor"] is None
        shot(screen, "display-tablet-paused", full=False)
    finally:
        context.close()
