"""The therapist's half of "a stop is always within reach", in the browser (real server,
real simulated rig over Zenoh, Debian Chromium): signing out while a session this user
started runs asks first, and a page whose sign-in ended keeps a working emergency stop (a
stop-only capability) that stops the rig; an approved recommendation shows the bands before
and after, asks, and is not offered again on the same sessions; Reset asks whether the
patient was checked and the audit row keeps the answer; after Stop the live page never
shows "running" again. Screenshots at 1280 and 768 px under tests/web/screenshots/."""

from __future__ import annotations

import asyncio
import re
import threading
from typing import Any

from playwright.sync_api import Page, ViewportSize, expect

from tests.server.test_patients import _sessions_at
from tests.web.conftest import TABLET, Stack, shot, sign_in, wait_until, watch_origin
from tests.web.test_live import _api, running_session

DESKTOP: ViewportSize = {"width": 1280, "height": 900}


def _shots(page: Page, name: str, full: bool = True) -> None:
    """``<name>-1280.png`` and ``<name>-768.png`` of the page as it is (a dialog: of the
    screen, where it stands over the page)."""
    for size, width in ((DESKTOP, "1280"), (TABLET, "768")):
        page.set_viewport_size(size)
        shot(page, f"{name}-{width}", full=full)


def _audit(stack: Stack, action: str) -> list[dict[str, Any]]:
    with _api(stack) as client:
        rows: list[dict[str, Any]] = client.get("/api/audit", params={"limit": 200}).json()
    return [r for r in rows if r["action"] == action]


def _holds_capability(page: Page, rigs: str) -> bool:
    return bool(page.evaluate("document.documentElement.dataset.stopOnly") == rigs)


def test_signing_out_during_a_session_asks_and_the_other_tab_keeps_a_working_estop(
    rig_stack: Stack, tab: Page
) -> None:
    stack = rig_stack
    assert stack.rig is not None
    core: Any = stack.rig.core
    offsite = watch_origin(tab, stack.base)
    session = running_session(stack)
    live = tab  # the live page, in one tab
    sign_in(live, stack.base, path=f"/sessions/{session['id']}/live")
    expect(live.get_by_test_id("rig-state")).to_have_text("running")
    other = live.context.new_page()  # another tab of the same browser: the same sign-in
    other.goto(stack.url("/patients"))
    expect(other.get_by_test_id("estop-rig-web")).to_be_visible()
    wait_until(lambda: _holds_capability(live, "rig-web") and _holds_capability(other, "rig-web"))

    # Signing out asks first, naming the rig and the patient; "Stay signed in" changes nothing.
    other.get_by_test_id("signout").click()
    warning = other.get_by_test_id("signout-warning")
    expect(warning).to_contain_text("rig-web is running the session of Ada Live (L-001)")
    expect(warning).to_contain_text("keep only the emergency stop of rig-web")
    _shots(other, "40-signout-warning", full=False)
    warning.get_by_test_id("signout-warning-cancel").click()
    expect(warning).to_have_count(0)
    expect(other.get_by_test_id("who")).to_be_visible()
    with _api(stack) as client:  # still tina's sign-ins: none was ended
        assert _audit(stack, "logout") == []
        assert client.get("/api/rigs/rig-web").json()["state"] == "running"

    other.get_by_test_id("signout").click()
    other.get_by_test_id("signout-anyway").click()
    expect(other).to_have_url(re.compile(r"/signin"))
    # The live tab learns that its sign-in ended and keeps only the emergency stop.
    note = live.get_by_test_id("stop-only-note")
    expect(note).to_contain_text("Signed out: this page keeps the emergency stop of rig-web")
    expect(live).to_have_url(re.compile(r"/signin"))
    assert core.state.value == "running"  # the rig runs on: the page must still stop it
    _shots(live, "41-signed-out-keeps-estop")
    live.get_by_test_id("estop-rig-web").click()
    wait_until(lambda: core.state.value == "estop")
    expect(live.get_by_test_id("estop-result")).to_contain_text("emergency stop confirmed")
    _shots(live, "42-signed-out-estop-done")
    [row] = _audit(stack, "emergency_stop")
    assert row["username"] == "tina" and row["new"]["via"] == "stop-only capability"
    assert row["new"]["accepted"] is True
    assert offsite == []


def test_an_approval_shows_the_bands_asks_and_is_not_offered_again(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    with _api(stack) as client:
        stage = client.get("/api/stages").json()[0]["id"]
        r = client.post(
            "/api/patients",
            json={"code": "A-1", "name": "Ada Approve", "stage_id": stage, "a_h": 0.03},
        )
        pid = int(r.json()["id"])
    _sessions_at(stack.app, pid, 0.03, [-30, -20, -10])
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    card = tab.get_by_test_id("recommendation")
    expect(card).to_contain_text("3.5 cm")
    card.get_by_test_id("approve").click()
    dialog = tab.get_by_test_id("approve-confirm")
    bands = dialog.get_by_test_id("approve-bands")
    expect(bands).to_contain_text("0 – 3.0 cm")
    expect(bands).to_contain_text("0 – 3.5 cm")
    _shots(tab, "43-approve-confirm", full=False)
    dialog.get_by_test_id("approve-confirm-cancel").click()  # "Not now": nothing sent
    expect(dialog).to_have_count(0)
    with _api(stack) as client:
        assert client.get(f"/api/patients/{pid}").json()["a_h"] == 0.03
    card.get_by_test_id("approve").click()
    dialog.get_by_test_id("approve-confirm-yes").click()
    expect(tab.get_by_test_id("ah-in-force")).to_contain_text("3.5 cm")
    # The same sessions do not recommend 4.0 cm: nothing to approve until new sessions.
    expect(card.get_by_test_id("recommendation-reason")).to_contain_text(
        "needs 3 new sessions of at least a minute at this a_h (0 so far)"
    )
    expect(card.get_by_test_id("recommendation-approved")).to_contain_text("Last approved by tina")
    expect(card.get_by_test_id("approve")).to_have_count(0)
    tab.reload()
    expect(card.get_by_test_id("recommendation-reason")).to_contain_text("0 so far")
    expect(card.get_by_test_id("approve")).to_have_count(0)
    _shots(tab, "44-approved-once")
    assert len(_audit(stack, "recommendation_approved")) == 1
    assert len(_audit(stack, "parameter_changed")) == 1
    assert offsite == []


def test_reset_asks_whether_the_patient_was_checked_and_the_audit_keeps_the_answer(
    rig_stack: Stack, tab: Page
) -> None:
    stack = rig_stack
    assert stack.rig is not None
    core: Any = stack.rig.core
    running_session(stack)
    with _api(stack) as client:
        assert client.post("/api/rigs/rig-web/estop", json={}).json()["accepted"] is True
    sign_in(tab, stack.base, path="/patients")
    latched = tab.get_by_test_id("latched-rig-web")
    expect(latched).to_contain_text("rig-web is in emergency stop")
    # the cause of an emergency stop is the press: the banner does not repeat it
    expect(latched).to_contain_text("rig-web is in emergency stop — check the patient, then Reset")
    expect(tab.get_by_test_id("stop-cause-rig-web")).to_have_count(0)
    tab.get_by_test_id("reset-rig-web").click()
    dialog = tab.get_by_test_id("reset-confirm")
    expect(dialog).to_contain_text("Have you checked the patient on rig-web?")
    _shots(tab, "45-reset-confirm", full=False)
    dialog.get_by_test_id("reset-confirm-cancel").click()  # "Not yet": no reset sent
    expect(dialog).to_have_count(0)
    assert core.state.value == "estop" and _audit(stack, "rig_reset") == []
    tab.get_by_test_id("reset-rig-web").click()
    dialog.get_by_test_id("reset-checked").click()
    expect(latched).to_have_count(0)
    wait_until(lambda: core.state.value == "idle")
    [row] = _audit(stack, "rig_reset")
    assert row["username"] == "tina"
    assert row["reason"] == (
        "reset from the dashboard: the therapist confirmed they checked the patient"
    )
    _shots(tab, "46-reset-done")


class SlowStream:
    """A loopback TCP proxy in front of the server: every byte passes, but what the server
    sends on a connection that carries a session's live stream reaches the browser
    ``delay_s`` late (a slow path for the long-lived stream: busy Wi-Fi, a buffering proxy);
    every other answer passes at once. So the answer to Stop arrives before the stream's
    last batches, which the rig sent while it still ran."""

    def __init__(self, target: str, delay_s: float) -> None:
        host, port = target.removeprefix("http://").split(":")
        self.target = (host, int(port))
        self.delay_s = delay_s
        self.loop = asyncio.new_event_loop()
        self.port = 0
        ready = threading.Event()
        threading.Thread(target=self._run, args=(ready,), daemon=True).start()
        assert ready.wait(10.0), "the proxy did not start"

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _run(self, ready: threading.Event) -> None:
        asyncio.set_event_loop(self.loop)
        server = self.loop.run_until_complete(asyncio.start_server(self._serve, "127.0.0.1", 0))
        self.port = server.sockets[0].getsockname()[1]
        ready.set()
        self.loop.run_forever()
        server.close()
        self.loop.close()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection(*self.target)
        stream = False
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def upstream() -> None:
            nonlocal stream
            while data := await reader.read(65536):
                if data.startswith(b"GET /api/sessions/") and b"/live " in data.split(b"\r\n")[0]:
                    stream = True
                up_writer.write(data)
                await up_writer.drain()
            up_writer.close()

        async def downstream() -> None:
            while data := await up_reader.read(65536):
                due = self.loop.time() + (self.delay_s if stream else 0.0)
                await queue.put((due, data))
            await queue.put((self.loop.time() + (self.delay_s if stream else 0.0), b""))

        async def deliver() -> None:
            while True:
                due, data = await queue.get()
                await asyncio.sleep(max(0.0, due - self.loop.time()))
                if not data:
                    break
                writer.write(data)
                await writer.drain()
            writer.close()

        tasks = [asyncio.ensure_future(f()) for f in (upstream, downstream, deliver)]
        await asyncio.gather(*tasks, return_exceptions=True)

    def close(self) -> None:
        """End every connection's tasks, then the loop (no coroutine is left pending for the
        garbage collector to finalise on a closed loop)."""

        async def shutdown() -> None:
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        asyncio.run_coroutine_threadsafe(shutdown(), self.loop).result(10.0)
        self.loop.call_soon_threadsafe(self.loop.stop)


_WATCH_STATE = """() => {
  window.__states = [];
  const read = () => {
    const el = document.querySelector('[data-testid="rig-state"]');
    window.__states.push(el ? el.textContent : "");
  };
  read();
  window.__watch = setInterval(read, 10);
}"""


def test_after_stop_the_live_page_never_shows_running_again(rig_stack: Stack, tab: Page) -> None:
    stack = rig_stack
    session = running_session(stack)
    slow = SlowStream(stack.base, delay_s=4.0)
    try:
        sign_in(tab, slow.base, path=f"/sessions/{session['id']}/live")
        expect(tab.get_by_test_id("rig-state")).to_have_text("running")
        wait_until(lambda: int(tab.get_by_test_id("live-samples").inner_text()) > 20)
        tab.evaluate(_WATCH_STATE)
        tab.get_by_test_id("stop").click()
        expect(tab.get_by_test_id("stop-result")).to_contain_text("Stop confirmed")
        # The rig's own word: the stream ends once the rig no longer runs the session.
        expect(tab.get_by_test_id("connection")).to_have_text("stream ended")
        states: list[str] = tab.evaluate("(clearInterval(window.__watch), window.__states)")
    finally:
        slow.close()
    assert states[0] == "running", states[:5]  # the watch read the page (canary)
    first_stop = next(i for i, s in enumerate(states) if s != "running")
    after = states[first_stop:]
    assert "running" not in after, _runs(after)
    print(f"\nthe page's state from Stop on, read every 10 ms: {_runs(after)}")
    _shots(tab, "47-after-stop")


def _runs(states: list[str]) -> list[tuple[str, int]]:
    """``["a", "a", "b"]`` → ``[("a", 2), ("b", 1)]``."""
    out: list[tuple[str, int]] = []
    for state in states:
        if out and out[-1][0] == state:
            out[-1] = (state, out[-1][1] + 1)
        else:
            out.append((state, 1))
    return out
