"""A session on a simulated rig (real server, real controller, real Zenoh on loopback),
driven from the dashboard: live values move, a live a_h change is accepted by the rig, Stop;
the review page shows charts, the change marked, metrics; a note; CSV export. The emergency
stop from the page stops the rig."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
from playwright.sync_api import Page, expect

from controller.law import REGION_COLOURS
from tests.server.conftest import PASSWORD
from tests.web.conftest import Stack, shot, sign_in, wait_until, watch_origin


@contextmanager
def _api(stack: Stack) -> Iterator[httpx.Client]:
    """The therapist's API client (signed in)."""
    with httpx.Client(base_url=stack.base, timeout=10.0) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": PASSWORD})
        r.raise_for_status()
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _patient(client: httpx.Client) -> int:
    stages = client.get("/api/stages").json()
    r = client.post(
        "/api/patients", json={"code": "L-001", "name": "Ada Live", "stage_id": stages[3]["id"]}
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _online(client: httpx.Client) -> None:
    wait_until(lambda: [r for r in client.get("/api/rigs").json() if r["online"]])


def _samples(page: Page) -> int:
    return int(page.get_by_test_id("live-samples").inner_text())


def _page_shot(page: Page, name: str) -> Path:
    """A full-page screenshot taken from the top of the page: a page scrolled while the test
    worked would draw the sticky emergency-stop bar at that scroll offset, over content, and
    leave its reserved place empty (an artefact of the capture, not of the page)."""
    page.evaluate("window.scrollTo(0, 0)")
    return shot(page, name)


_REGION_PIXELS = """(hexes) => {
  const canvas = document.querySelector('[data-testid="chart-regions"] canvas');
  const { data } = canvas.getContext("2d").getImageData(0, 0, canvas.width, canvas.height);
  const rgb = hexes.map((h) => [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16)));
  const counts = rgb.map(() => 0);
  for (let i = 0; i < data.length; i += 4)
    rgb.forEach(([r, g, b], k) => {
      const d = Math.abs(data[i] - r) + Math.abs(data[i + 1] - g) + Math.abs(data[i + 2] - b);
      if (d < 12) counts[k]++;
    });
  return counts;
}"""


def _palette() -> list[str]:
    """The regions' colours by code (``controller.law.REGION_COLOURS``, the one palette the
    dashboard's generated constants carry)."""
    return list(REGION_COLOURS)


def test_a_session_from_start_to_review(rig_stack: Stack, tab: Page) -> None:
    stack = rig_stack
    offsite = watch_origin(tab, stack.base)
    errors: list[str] = []
    tab.on("pageerror", lambda e: errors.append(f"{e}\n{e.stack}"))
    with _api(stack) as client:
        pid = _patient(client)
        _online(client)
    sign_in(tab, stack.base, path=f"/sessions/new?patient={pid}")
    picker = tab.get_by_test_id("rig-picker")
    expect(picker).to_contain_text("rig-web")
    expect(tab.get_by_test_id("exercise-drawing").locator("path")).to_have_count(1)
    shot(tab, "10-start-session")

    # A session prepared but not started can be cancelled.
    tab.get_by_role("button", name="Prepare without starting").click()
    expect(tab.get_by_test_id("created-session")).to_contain_text("not started")
    tab.get_by_test_id("cancel-session").click()
    expect(tab.get_by_test_id("created-session")).to_have_count(0)
    with _api(stack) as client:
        states = [s["state"] for s in client.get(f"/api/sessions?patient_id={pid}").json()]
    assert states == ["cancelled"], states

    tab.get_by_test_id("start").click()
    tab.wait_for_url("**/sessions/*/live")
    session_id = tab.url.rsplit("/", 2)[-2]

    # Live values move.
    expect(tab.get_by_test_id("rig-state")).to_have_text("running")
    wait_until(lambda: _samples(tab) > 20)
    first = (_samples(tab), tab.get_by_test_id("live-distance").inner_text())
    wait_until(lambda: _samples(tab) > first[0] + 50)
    assert tab.get_by_test_id("current-region").inner_text().split("\n")[0] in {
        "H-DR",
        "R-DR",
        "TS-SR",
        "SS-SR",
    }
    expect(tab.get_by_test_id("estop-rig-web")).to_be_visible()  # on every page while running
    # "Time in each region" draws each bar in its region's colour (the palette), not grey.
    palette = _palette()
    assert len(palette) == 4, palette
    wait_until(lambda: sum(tab.evaluate(_REGION_PIXELS, palette)) > 200)

    # A live a_h change: pending, then accepted by the rig.
    tab.get_by_test_id("live-ah-number").fill("4.5")
    tab.get_by_test_id("live-ah-reason").fill("patient steady")
    tab.get_by_test_id("live-ah-send").click()
    expect(tab.get_by_test_id("live-ah-status")).to_contain_text("accepted", timeout=15_000)
    assert stack.rig is not None
    wait_until(lambda: abs(stack.rig.core.params.a_h - 0.045) < 1e-9)  # type: ignore[union-attr]
    expect(tab.get_by_test_id("live-ah")).to_have_text("4.5 cm")
    # The 3D view starts hidden on the page holding Stop; a button shows it.
    expect(tab.get_by_test_id("viewer-hidden")).to_be_visible()
    expect(tab.get_by_test_id("viewer-toggle")).to_have_text("Show the 3D view")
    # The time axis is session time (s since the start), not the rig's uptime.
    x_min = float(tab.evaluate("window.__rehabLiveT?.[0] ?? -1"))
    assert 0.0 <= x_min < 60.0, x_min
    # Out of range or letters: the old "accepted" goes, the reason shows, Send is off.
    for bad, words in (("99", "from 0 to 30 cm"), ("abc", "not a number")):
        tab.get_by_test_id("live-ah-number").fill(bad)
        expect(tab.get_by_test_id("live-ah-status")).to_have_count(0)
        expect(tab.get_by_test_id("live-ah-error")).to_contain_text(words)
        expect(tab.get_by_test_id("live-ah-send")).to_be_disabled()
    _page_shot(tab, "11-live-a_h-refused")
    tab.get_by_test_id("live-ah-number").fill("4.5")
    time.sleep(1.5)
    _page_shot(tab, "11-live-session")
    # A reload mid-session draws the recent history at once (the stream starts with up to
    # 20 s of it), on the same session-time axis.
    # "Time in each region" still counts the whole session, not just that history.
    before = tab.evaluate("window.__rehabLiveT")
    counted = sum(tab.evaluate("window.__rehabLiveCounts"))
    tab.reload()
    expect(tab.get_by_test_id("rig-state")).to_have_text("running")
    wait_until(lambda: tab.evaluate("window.__rehabLiveT?.[1] ?? 0") > 0)
    t_first, t_last = tab.evaluate("window.__rehabLiveT")
    assert t_last - t_first > 3.0 and t_first >= 0.0, (t_first, t_last)
    assert t_last >= before[1] - 1.0, (before, t_last)
    recounted = sum(tab.evaluate("window.__rehabLiveCounts"))
    assert recounted >= 0.9 * counted > 0, (counted, recounted)
    _page_shot(tab, "11-live-reloaded")

    tab.get_by_test_id("stop").click()
    expect(tab.get_by_test_id("stop-result")).to_contain_text("Stop confirmed")
    with _api(stack) as client:
        wait_until(lambda: client.get(f"/api/sessions/{session_id}").json()["metrics"], 30.0)

    # The review page.
    tab.goto(stack.url(f"/sessions/{session_id}"))
    expect(tab.get_by_test_id("review")).to_have_attribute("data-ready", "yes")
    expect(tab.get_by_test_id("metrics")).to_contain_text("Typical distance from the path")
    expect(tab.get_by_test_id("param-changes")).to_contain_text("1 live parameter change")
    for chart in ("review-distance", "review-force"):
        expect(tab.get_by_test_id(chart).locator("canvas")).to_be_visible()
    assert tab.get_by_test_id("review-path").locator(".trace").count() >= 1  # the trace
    tab.get_by_test_id("note-text").fill("Good effort; tired after 3 minutes.")
    tab.get_by_test_id("note-add").click()
    expect(tab.get_by_test_id("notes")).to_contain_text("Good effort; tired after 3 minutes.")
    with tab.expect_download() as download:
        tab.get_by_test_id("csv").click()
    lines = Path(download.value.path()).read_text().splitlines()
    assert len(lines) > 1000 and "seq" in lines[0]
    _page_shot(tab, "12-session-review")

    # Progress follows the live change: the session counts with the a_h in force after it.
    tab.goto(stack.url(f"/patients/{pid}/progress"))
    expect(tab.get_by_test_id("progress-charts").locator("canvas").first).to_be_visible()
    shot(tab, "13-progress")
    assert offsite == []
    assert errors == [], errors


def running_session(stack: Stack) -> dict[str, Any]:
    """A new patient's session started on rig-web (put online first), as the API made it."""
    with _api(stack) as client:
        pid = _patient(client)
        _online(client)
        r = client.post("/api/sessions", json={"patient_id": pid, "rig_id": "rig-web"})
        assert r.status_code == 201, r.text
        created: dict[str, Any] = r.json()
        return created


def test_the_emergency_stop_on_the_page_stops_the_rig(rig_stack: Stack, tab: Page) -> None:
    stack = rig_stack
    assert stack.rig is not None
    offsite = watch_origin(tab, stack.base)
    session = running_session(stack)
    sign_in(tab, stack.base, path="/patients")
    button = tab.get_by_test_id("estop-rig-web")
    expect(button).to_be_visible()
    expect(tab.get_by_test_id("patient-table")).to_contain_text("running now")
    shot(tab, "14-estop-bar")
    # At tablet width Sign out stays one line inside the top bar (with the name it moves under
    # the links when the row is full: test_admin checks the name), and the e-stop bar takes
    # its own space above the top bar: nothing lies under it at the top of the page.
    bar = tab.locator(".estop-bar").bounding_box()
    top = tab.locator("header.top").bounding_box()
    signout = tab.get_by_test_id("signout").bounding_box()
    assert bar and top and signout
    assert bar["y"] + bar["height"] <= top["y"] + 0.5, (bar, top)
    assert signout["height"] < 56, signout
    bottom, right = top["y"] + top["height"], top["x"] + top["width"]
    assert signout["y"] >= top["y"] and signout["y"] + signout["height"] <= bottom, (signout, top)
    assert signout["x"] + signout["width"] <= right, (signout, top)
    # Scrolled down, the e-stop stays in view; a control above that gets the keyboard focus
    # is scrolled to below the bar, not under it.
    tab.goto(stack.url(f"/patients/{session['patient_id']}"))
    first = tab.locator("main button").first
    expect(first).to_be_visible()
    tab.evaluate("window.scrollTo(0, document.body.scrollHeight)")
    expect(button).to_be_in_viewport()
    first.focus()
    focused = first.bounding_box()
    bar = tab.locator(".estop-bar").bounding_box()
    assert focused and bar and focused["y"] >= bar["y"] + bar["height"] - 0.5, (focused, bar)
    tab.goto(stack.url("/patients"))  # the stop below from the list, as before
    expect(tab.get_by_test_id("patient-table")).to_contain_text("running now")

    # Keyboard reachable: focus the button and press Enter; the rig itself latches the stop
    # (how fast is a figure of benchmarks/web_bench.py, not a threshold here: this one
    # process holds the browser's server, the rig and every earlier test's heap).
    core: Any = stack.rig.core
    assert core.state.value == "running"  # canary: the rig was running before the press
    button.focus()
    tab.keyboard.press("Enter")
    wait_until(lambda: core.state.value == "estop")
    expect(tab.get_by_test_id("estop-result")).to_contain_text("emergency stop confirmed")
    with _api(stack) as client:
        wait_until(lambda: client.get("/api/rigs/rig-web").json()["state"] == "estop")
    # The therapist sees why the rig cannot be used, the list no longer says "running now",
    # and the therapist can reset the rig.
    expect(tab.get_by_test_id("latched-rig-web")).to_contain_text(
        "rig-web is in emergency stop — check the patient, then Reset"
    )
    expect(tab.get_by_test_id("patient-table")).not_to_contain_text("running now")
    shot(tab, "15-estop-done")
    # The session's live page says what happened and where to go (not a green "live").
    tab.goto(stack.url(f"/sessions/{session['id']}/live"))
    expect(tab.get_by_test_id("stopped-notice")).to_contain_text("ended by an emergency stop")
    expect(tab.get_by_test_id("connection")).not_to_have_text("● live")
    expect(tab.get_by_test_id("live-ah-permanent")).to_contain_text("next sessions")
    _page_shot(tab, "15-live-after-estop")
    tab.goto(stack.url("/patients"))
    tab.get_by_test_id("reset-rig-web").click()
    tab.get_by_test_id("reset-checked").click()  # "have you checked the patient?"
    expect(tab.get_by_test_id("latched-rig-web")).to_have_count(0)
    with _api(stack) as client:
        wait_until(lambda: client.get("/api/rigs/rig-web").json()["state"] == "idle")
        audit = client.get("/api/audit", params={"limit": 20}).json()
    assert any(a["action"] == "rig_reset" and a["username"] == "tina" for a in audit), audit
    assert offsite == []


def test_an_engineer_sees_the_rig_and_its_raw_stream_without_names(
    rig_stack: Stack, tab: Page
) -> None:
    stack = rig_stack
    offsite = watch_origin(tab, stack.base)
    running_session(stack)
    sign_in(tab, stack.base, username="erin")
    expect(tab.get_by_test_id("rig-table")).to_contain_text("rig-web")
    tab.get_by_role("link", name="rig-web").click()
    expect(tab.get_by_test_id("rig-page-state")).to_have_text("running")
    wait_until(lambda: tab.get_by_test_id("raw-stream").inner_text().count("\n") > 5)
    shot(tab, "16-engineer-rig")
    page = tab.content()
    assert "Ada Live" not in page and "L-001" not in page
    assert offsite == []


def test_alt_e_presses_the_emergency_stop_wherever_the_focus_is(
    rig_stack: Stack, tab: Page
) -> None:
    """Alt+E (the page's own key handler, not the browser's accesskey, whose modifiers vary)
    stops the running rig with the focus in a text field of the page."""
    stack = rig_stack
    assert stack.rig is not None
    core: Any = stack.rig.core
    session = running_session(stack)
    sign_in(tab, stack.base, path=f"/sessions/{session['id']}/live")
    expect(tab.get_by_test_id("estop-rig-web")).to_be_visible()
    tab.get_by_test_id("live-ah-reason").focus()
    tab.keyboard.press("Alt+KeyE")
    wait_until(lambda: core.state.value == "estop")
    expect(tab.get_by_test_id("estop-result")).to_contain_text("emergency stop confirmed")
    with _api(stack) as client:
        wait_until(lambda: client.get("/api/rigs/rig-web").json()["state"] == "estop")
        assert client.post("/api/rigs/rig-web/reset", json={}).status_code == 200
        wait_until(lambda: client.get("/api/rigs/rig-web").json()["state"] == "idle")
