"""The new-session form checks the exercise as the server and the rig do, in cm and s: a
negative size, a period of 0 or a path outside the green ring turn Start off with the
reason in words and draw nothing misleading; the page asks the rig's own check
(POST /api/exercise-check: controller.protocol.exercise_issue with the patient's a_t) and
its verdict agrees with it; a refusal that still comes back is shown in centimetres and
the green ring's words, by its problem's code, not metres and radians."""

from __future__ import annotations

import json
import math

import httpx
from playwright.sync_api import Page, Route, expect

from controller.protocol.messages import WORKSPACE, Exercise, exercise_issue, exercise_problem
from tests.web.conftest import Stack, shot, sign_in, wait_until
from tests.web.test_dashboard import DESKTOP, TABLET, _api, _new_patient

RADIUS = "Radius (cm)"
PERIOD = "Speed: seconds per repetition"


def _ring(client: httpx.Client, pid: int) -> tuple[float, float, float]:
    """The patient's a_t and the ring [lo, hi] a path must stay in (cm), from the API."""
    a_t = client.get(f"/api/patients/{pid}").json()["effective"]["radii"]["a_t"]
    g = client.get("/api/rigs").json()[0]["geometry"]
    lo = (g["reach_min_m"] + g["margin_m"] + a_t) * 100
    hi = (g["reach_max_m"] - g["margin_m"] - a_t) * 100
    return a_t, lo, hi


def _reasons(page: Page) -> list[str]:
    """Why Start is off, once the rig's check (asked of the server as the fields change)
    has answered for the exercise now on the form."""
    expect(page.get_by_test_id("start-blocked")).to_have_attribute("data-checking", "no")
    return page.get_by_test_id("start-blocked").locator("li").all_inner_texts()


def test_the_exercise_is_checked_inline_as_the_rig_checks_it(stack: Stack, tab: Page) -> None:
    from server.rigs.models import Rig

    with stack.app.state.db.writer() as db:
        db.add(Rig(id="rig-n"))
        db.commit()
    with _api(stack) as client:
        pid = _new_patient(client, "NS-1")
        a_t, lo, hi = _ring(client, pid)
    sign_in(tab, stack.base, path=f"/sessions/new?patient={pid}")
    start, drawing = tab.get_by_test_id("start"), tab.get_by_test_id("exercise-drawing")
    expect(drawing).to_have_count(1)
    assert _reasons(tab) == ["No rig is online."]  # the only reason for a good exercise

    tab.get_by_label(RADIUS).fill("-5")
    expect(tab.get_by_test_id("problem-size0")).to_contain_text("Radius must be")
    expect(tab.get_by_test_id("start-blocked")).to_contain_text("above 0")
    expect(drawing).to_have_count(0)  # nothing drawn for a negative size (no mirrored path)
    expect(tab.get_by_test_id("no-drawing")).to_be_visible()
    expect(start).to_be_disabled()
    shot(tab, "42-new-session-invalid")
    tab.get_by_test_id("exercise-kind").select_option("figure8")
    tab.get_by_label("Width (cm)").fill("-5")
    expect(tab.get_by_test_id("problem-size0")).to_contain_text("Width must be")
    expect(drawing).to_have_count(0)

    tab.get_by_test_id("exercise-kind").select_option("circle")
    tab.get_by_label(RADIUS).fill("10")
    tab.get_by_label(PERIOD).fill("0")
    expect(tab.get_by_test_id("problem-period")).to_have_text(
        "Seconds per repetition must be from 1 to 120."
    )
    tab.get_by_label(PERIOD).fill("8")
    expect(tab.get_by_test_id("problem-period")).to_have_count(0)

    # Radius 45 cm around (0, 45): outside the same green ring the legend states.
    tab.get_by_label(RADIUS).fill("45")
    # (The rig measures the point against its reach, 12 cm past it; the green ring keeps a_t
    # more from the edges.)
    ring = f"green ring, {lo:.0f} to {hi:.0f} cm from the base"
    blocked = tab.get_by_test_id("start-blocked")
    expect(blocked).to_contain_text("Part of the path is 12.0 cm beyond what the arm can reach")
    expect(blocked).to_contain_text("Keep the whole path in the " + ring)
    expect(tab.get_by_test_id("workspace-legend")).to_contain_text(f"{lo:.0f} cm to {hi:.0f} cm")
    for size in (DESKTOP, TABLET):
        tab.set_viewport_size(size)
        shot(tab, f"43-new-session-outside-{size['width']}")
    tab.set_viewport_size(DESKTOP)

    # The page refuses exactly what the rig's own check refuses (the nominal arm, a_t).
    cases = [
        ("circle", 10, 10, 0, 45, 0, 8),
        ("circle", 20, 20, 0, 40, 0, 8),
        ("circle", 45, 45, 0, 45, 0, 8),
        ("circle", 10, 10, 0, 45, 0, 1),  # 63 cm/s: fine
        ("circle", 20, 20, 0, 40, 0, 1),  # 126 cm/s: too fast
        ("ellipse", 25, 10, 0, 40, 30, 8),
        ("ellipse", 10, 30, 0, 40, 0, 8),
        ("line", 25, 25, 10, 40, 45, 4),
        ("line", 30, 30, 0, 20, 90, 6),
        ("figure8", 40, 20, 0, 45, 0, 10),
        ("figure8", 40, 20, 0, 45, 0, 1.5),
    ]
    for kind, s0, s1, cx, cy, angle, period in cases:
        tab.get_by_test_id("exercise-kind").select_option(kind)
        fields = {"Centre x (cm)": cx, "Centre y (cm, away from the base)": cy, PERIOD: period}
        fields[{"circle": RADIUS, "line": "Half-length (cm)", "ellipse": "Semi-axis x (cm)",
                "figure8": "Width (cm)"}[kind]] = s0  # fmt: skip
        if kind in ("ellipse", "figure8"):
            fields["Semi-axis y (cm)" if kind == "ellipse" else "Height (cm)"] = s1
        if kind in ("ellipse", "line"):
            fields["Angle (°)"] = angle
        for label, value in fields.items():
            tab.get_by_label(label).fill(str(value))
        ex = Exercise.model_construct(
            kind=kind,
            center=(cx / 100, cy / 100),
            size=(s0 / 100, (s1 if kind in ("ellipse", "figure8") else s0) / 100),
            angle=math.radians(angle),
            period=float(period),
        )
        rig = exercise_problem(ex, l1=WORKSPACE.l1, l2=WORKSPACE.l2, a_t=a_t)
        page = [r for r in _reasons(tab) if r != "No rig is online."]
        assert bool(page) == bool(rig), (kind, s0, s1, cx, cy, angle, period, page, rig)
        if "speed" in rig:
            assert any("Too fast" in r and "cm/s" in r for r in page), page


def test_a_refusal_is_shown_in_the_pages_units(rig_stack: Stack, tab: Page) -> None:
    with _api(rig_stack) as client:
        pid = _new_patient(client, "NS-2")
        wait_until(lambda: [r for r in client.get("/api/rigs").json() if r["online"]])
        _, lo, hi = _ring(client, pid)
    sign_in(tab, rig_stack.base, path=f"/sessions/new?patient={pid}")
    start = tab.get_by_test_id("start")
    expect(start).to_be_enabled(timeout=30_000)
    expect(tab.get_by_test_id("start-blocked")).to_have_count(0)

    # A good exercise is accepted by the real server: prepared, then cancelled.
    tab.get_by_test_id("prepare").click()
    expect(tab.get_by_test_id("created-session")).to_be_visible()
    tab.get_by_test_id("cancel-session").click()
    expect(tab.get_by_test_id("created-session")).to_have_count(0)

    # A rig whose own check still refuses (say, its arm differs from what it reported)
    # answers with its wording in metres and radians, and the problem's code and numbers
    # (what the server sends for a rig's ConfigAck.problem); the page says it in cm, by the
    # code, not by reading the English.
    path = Exercise.model_construct(kind="circle", center=(0.0, 0.45), size=(0.45, 0.45))
    issue = exercise_issue(path)
    assert issue is not None and issue.code == "path-outside-reach"
    words = "rig rig-web refused the configuration: " + issue.detail
    assert " m " in words and "rad" in words

    def refuse(route: Route) -> None:
        if route.request.method != "POST":
            route.fallback()
            return
        body = {"type": f"urn:rehab:problem:{issue.code}", "title": "Conflict", "status": 409,
                "detail": words, "code": issue.code, "values": issue.values}  # fmt: skip
        route.fulfill(status=409, content_type="application/problem+json", body=json.dumps(body))

    tab.route("**/api/sessions", refuse)
    start.click()
    error = tab.get_by_test_id("start-error")
    expect(error).to_contain_text("rig-web refused the exercise: the path leaves what the arm")
    expect(error).to_contain_text("(0.0 cm, 90.0 cm) is 90.0 cm from the base")
    expect(error).to_contain_text(f"green ring, {lo:.0f} to {hi:.0f} cm from the base")
    assert " m " not in error.inner_text() and "rad" not in error.inner_text()
    shot(tab, "44-new-session-refused")
