"""The therapist's day without a rig: sign in, create a patient, move a_h and see the radii
and the stiffness curve follow, save with a reason and find it in the history, sign out and
the old cookie no longer works; anonymous access goes to sign-in; an engineer cannot open
patient pages; no request leaves the server's origin; the recommended a_h dismissed on the
server (audited, in the history); the exercise drawn in the rig's workspace; a stored session's
review page at desktop and tablet widths."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import httpx
from playwright.sync_api import Page, ViewportSize, expect

from tests.server.insight_sessions import add_chunks
from tests.server.test_dashboard_api import GOOD, add_finished_sessions
from tests.web.conftest import Stack, shot, sign_in, watch_origin

DESKTOP: ViewportSize = {"width": 1280, "height": 900}
TABLET: ViewportSize = {"width": 768, "height": 1024}


def _radius(page: Page, name: str) -> float:
    text = page.get_by_test_id(f"radius-{name}").inner_text()
    return float(text.replace("cm", "").strip())


def _curve_pixels(page: Page) -> bytes:
    return page.get_by_test_id("stiffness-chart").locator("canvas").screenshot()


def test_therapist_creates_a_patient_sets_a_h_and_signs_out(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    tab.goto(stack.url("/patients"))
    expect(tab).to_have_url(stack.url("/signin?next=%2Fpatients"))
    shot(tab, "01-sign-in")
    sign_in(tab, stack.base, path="/signin?next=%2Fpatients")
    expect(tab).to_have_url(stack.url("/patients"))

    # Create a patient; a blank name is refused in words.
    tab.get_by_test_id("new-patient").click()
    form = tab.get_by_test_id("patient-form")
    form.get_by_label("Code").fill("W-001")
    form.get_by_label("Name").fill("   ")
    form.get_by_label("Recovery stage").select_option(index=2)
    form.get_by_role("button", name="Create the patient").click()
    expect(form.get_by_role("alert")).to_contain_text("name is required")
    form.get_by_label("Name").fill("Grace Hopper")
    form.get_by_role("button", name="Create the patient").click()
    expect(tab.get_by_role("heading", name="Grace Hopper")).to_be_visible()
    patient_url = tab.url

    # Letters, an empty field or an out-of-range value never save (no silent a_h = 0 cm):
    # an inline error in words, and Save is off.
    number, save = tab.get_by_test_id("ah-number"), tab.get_by_test_id("ah-save")
    for bad, words in (
        ("abc", "not a number"),
        ("", "Enter a_h"),
        ("500", "from 0 to 30 cm"),
        ("-3", "from 0 to 30 cm"),
    ):
        number.fill(bad)
        expect(tab.get_by_test_id("ah-error")).to_contain_text(words)
        expect(save).to_be_disabled()
        expect(tab.get_by_test_id("radii")).to_have_count(0)  # no preview of another value
    shot(tab, "02-patient-a_h-invalid")
    tab.get_by_role("button", name="Back to").click()
    expect(tab.get_by_test_id("ah-error")).to_have_count(0)

    # Move a_h: radii and the k_p curve follow before anything is saved.
    a_h0, a_r0 = _radius(tab, "a_h"), _radius(tab, "a_r")
    before = _curve_pixels(tab)
    tab.get_by_test_id("ah-number").fill("9.0")
    expect(tab.get_by_test_id("radius-a_h")).to_have_text("9.00 cm")
    assert _radius(tab, "a_r") > a_r0 and _radius(tab, "a_i") > 9.0
    assert _radius(tab, "a_h") != a_h0
    tab.wait_for_timeout(200)
    assert _curve_pixels(tab) != before
    # The legend names the chart's four zones (0–a_h, a_h–a_r, a_r–a_t, beyond a_t).
    expect(tab.locator(".ah-preview .legend-regions > span")).to_have_count(4)
    shot(tab, "02-patient-a_h-preview")

    # Saving needs a reason; then the change is in the history.
    tab.get_by_test_id("ah-save").click()
    expect(tab.get_by_role("alert").first).to_contain_text("reason")
    tab.get_by_test_id("ah-reason").fill("more control in the last sessions")
    tab.get_by_test_id("ah-save").click()
    expect(tab.get_by_test_id("patient-notice")).to_contain_text("Saved")
    history = tab.get_by_test_id("history")
    expect(history).to_contain_text("more control in the last sessions")
    expect(history).to_contain_text("9.0 cm")
    shot(tab, "03-patient-saved-history")

    # The list shows the patient with the new a_h; search finds them.
    tab.get_by_role("link", name="Patients").click()
    tab.get_by_test_id("patient-search").fill("hopper")
    table = tab.get_by_test_id("patient-table")
    expect(table).to_contain_text("W-001")
    expect(table).to_contain_text("9.0 cm")
    shot(tab, "04-patient-list")

    # Sign out: the old cookie no longer works on the server.
    cookie = {c["name"]: c["value"] for c in tab.context.cookies()}["rehab_session"]
    assert (
        httpx.get(stack.url("/api/auth/me"), cookies={"rehab_session": cookie}).status_code == 200
    )
    expect(tab.get_by_test_id("signout")).to_have_text("Sign out (all devices)")
    tab.get_by_test_id("signout").click()
    expect(tab.get_by_test_id("signin-notice")).to_contain_text("signed out")
    r = httpx.get(stack.url("/api/auth/me"), cookies={"rehab_session": cookie})
    assert r.status_code == 401, r.text
    tab.goto(patient_url)
    expect(tab.get_by_label("Username")).to_be_visible()
    assert offsite == []


def test_expired_sign_in_returns_to_sign_in_keeping_the_page(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    sign_in(tab, stack.base)
    tab.goto(stack.url("/patients?x=1"))
    expect(tab.get_by_test_id("patient-table")).to_be_visible()
    tab.context.clear_cookies()  # the sign-in is gone, as when it expires
    tab.get_by_label("show archived patients").check()  # the page asks the server again
    expect(tab.get_by_test_id("signin-notice")).to_contain_text("sign-in has ended")
    assert "next=%2Fpatients%3Fx%3D1" in tab.url, tab.url
    shot(tab, "05-sign-in-again")
    sign_in(tab, stack.base, path=tab.url.removeprefix(stack.base))
    expect(tab).to_have_url(stack.url("/patients?x=1"))
    assert offsite == []


def test_anonymous_pages_go_to_sign_in(stack: Stack, tab: Page) -> None:
    for path in ("/", "/patients", "/patients/1", "/sessions/abc", "/engineering", "/sessions/new"):
        tab.goto(stack.url(path))
        expect(tab.get_by_label("Username")).to_be_visible()
        assert tab.url.startswith(stack.url("/signin")), tab.url


def test_an_engineer_cannot_open_patient_pages(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    # A patient exists (created by the API as a therapist).
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": _password()})
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        stage = client.get("/api/stages").json()[0]["id"]
        pid = client.post(
            "/api/patients", json={"code": "E-1", "name": "Secret Name", "stage_id": stage}
        ).json()["id"]
    sign_in(tab, stack.base, username="erin")
    expect(tab).to_have_url(stack.url("/engineering"))
    for path in ("/patients", f"/patients/{pid}", f"/patients/{pid}/progress", "/sessions/x"):
        tab.goto(stack.url(path))
        expect(tab.get_by_test_id("not-for-engineers")).to_contain_text("for therapists and admins")
        assert "Secret Name" not in tab.content()
    shot(tab, "06-engineer-refused")
    tab.goto(stack.url("/engineering"))
    expect(tab.get_by_role("heading", name="Rigs")).to_be_visible()
    assert "Secret Name" not in tab.content()
    shot(tab, "07-engineering")
    # An unknown rig's page says so and nothing else (no empty stops or stream sections).
    tab.goto(stack.url("/engineering/rigs/zzz"))
    expect(tab.get_by_role("alert")).to_be_visible()
    expect(tab.get_by_text("None recorded.")).to_have_count(0)
    expect(tab.get_by_text("not running a session")).to_have_count(0)
    assert offsite == []


def test_api_docs_work_offline(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    tab.goto(stack.url("/redoc"))
    expect(tab.get_by_text("rehab session server").first).to_be_visible(timeout=45_000)
    shot(tab, "08-redoc", full=False)  # the whole API is a very long page
    # Swagger UI 5 from the build reads the OpenAPI 3.1 spec: operations are drawn.
    tab.goto(stack.url("/docs"))
    expect(tab.locator(".opblock").first).to_be_visible(timeout=45_000)
    expect(tab.get_by_text("Unable to render this definition")).to_have_count(0)
    shot(tab, "09-swagger", full=False)
    assert offsite == []


def _password() -> str:
    from tests.server.conftest import PASSWORD

    return PASSWORD


@contextlib.contextmanager
def _api(stack: Stack) -> Iterator[httpx.Client]:
    """An API client signed in as the therapist."""
    with httpx.Client(base_url=stack.base) as client:
        r = client.post("/api/auth/login", json={"username": "tina", "password": _password()})
        client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        yield client


def _new_patient(client: httpx.Client, code: str, a_h: float = 0.03) -> int:
    stage = client.get("/api/stages").json()[0]["id"]
    r = client.post(
        "/api/patients", json={"code": code, "name": "Ada Lovelace", "stage_id": stage, "a_h": a_h}
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_dismissing_the_recommendation_is_kept_on_the_server(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    with _api(stack) as client:
        pid = _new_patient(client, "D-1")
    add_finished_sessions(stack.app, pid, [GOOD, GOOD, GOOD])
    sign_in(tab, stack.base, path=f"/patients/{pid}")
    card = tab.get_by_test_id("recommendation")
    expect(card).to_contain_text("3.5 cm")
    for size, name in (
        (DESKTOP, "12-patient-recommendation-1280"),
        (TABLET, "12-patient-recommendation-768"),
    ):
        tab.set_viewport_size(size)
        shot(tab, name)
    card.get_by_test_id("dismiss").click()
    card.get_by_test_id("dismiss-reason").fill("shoulder pain today")
    card.get_by_test_id("dismiss-confirm").click()
    expect(card.get_by_test_id("recommendation-dismissed")).to_contain_text("Dismissed by tina")
    history = tab.get_by_test_id("history")
    expect(history).to_contain_text("recommendation dismissed")
    expect(history).to_contain_text("shoulder pain today")
    shot(tab, "13-patient-recommendation-dismissed")
    # Another browser (no local state) sees it dismissed too: the server keeps it.
    other = tab.context.browser.new_context(viewport=TABLET)  # type: ignore[union-attr]
    try:
        page = other.new_page()
        sign_in(page, stack.base, path=f"/patients/{pid}")
        expect(page.get_by_test_id("recommendation-dismissed")).to_contain_text("shoulder pain")
        expect(page.get_by_test_id("approve")).to_have_count(0)
    finally:
        other.close()
    with _api(stack) as client:
        rows = client.get(
            "/api/audit", params={"entity": "patient", "entity_id": str(pid), "limit": 50}
        ).json()
    assert [r["username"] for r in rows if r["action"] == "recommendation_dismissed"] == ["tina"]
    assert offsite == []


def test_the_exercise_is_drawn_in_the_rigs_workspace(stack: Stack, tab: Page) -> None:
    from server.rigs.models import Rig

    offsite = watch_origin(tab, stack.base)
    with stack.app.state.db.writer() as db:
        db.add(Rig(id="rig-w", name="ward 2"))
        db.commit()
    with _api(stack) as client:
        pid = _new_patient(client, "W-2")
        geometry = client.get("/api/rigs").json()[0]["geometry"]
    sign_in(tab, stack.base, path=f"/sessions/new?patient={pid}")
    drawing = tab.get_by_test_id("exercise-drawing")
    reach_cm = (geometry["l1_m"] + geometry["l2_m"]) * 100
    expect(drawing.locator("svg")).to_have_attribute("data-reach-cm", f"{reach_cm:.1f}")
    expect(drawing.get_by_test_id("reach-usable")).to_have_count(1)
    legend = tab.get_by_test_id("workspace-legend")
    expect(legend).to_contain_text(f"up to {reach_cm:.0f} cm")
    expect(legend).to_contain_text("nominal arm")  # the status does not carry the links yet
    expect(drawing.get_by_role("alert")).to_have_count(0)
    for size, name in ((DESKTOP, "14-new-session-1280"), (TABLET, "14-new-session-768")):
        tab.set_viewport_size(size)
        shot(tab, name)
    # A path that reaches past the usable ring is shown as refused before starting.
    tab.get_by_label("Centre y (cm, away from the base)").fill("75")
    expect(drawing.get_by_role("alert")).to_contain_text("outside the green ring")
    # ... and the rig's check, asked of the server, says why Start is off.
    blocked = tab.get_by_test_id("start-blocked")
    expect(blocked).to_have_attribute("data-checking", "no")
    expect(blocked).to_contain_text("beyond what the arm can reach")
    shot(tab, "15-new-session-out-of-reach")
    assert offsite == []


def _stored_session(
    stack: Stack, pid: int, seconds: float, params: dict[str, Any] | None = None
) -> str:
    """A completed session with ``seconds`` of simulated telemetry, stored and finalised
    (law parameters ``params``, by default only ``a_h`` = 3 cm over the law's defaults)."""
    import uuid

    from controller.protocol import Exercise
    from server.db import utcnow
    from server.demo import simulated_samples
    from server.rigs.models import Rig
    from server.sessions.models import SessionState, TherapySession
    from server.sessions.service import finalise_session

    samples = simulated_samples("tremor", 0.03, seconds, seed=3)
    sid = str(uuid.uuid4())
    with stack.app.state.db.writer() as db:
        if db.get(Rig, "rig-r") is None:
            db.add(Rig(id="rig-r"))
        now = utcnow()
        db.add(
            TherapySession(
                id=sid, patient_id=pid, rig_id="rig-r", exercise=Exercise().model_dump(),
                params=params or {"a_h": 0.03}, state=SessionState.COMPLETED.value,
                reason="test",
                created_at=now, started_at=now, ended_at=now, first_seq=0,
                last_seq=int(samples["seq"][-1]), created_by="tina",
            )
        )  # fmt: skip
        db.flush()
        add_chunks(db, sid, samples)
        db.flush()
        finalise_session(db, sid)
        db.commit()
    return sid


def test_a_stored_sessions_review_at_desktop_and_tablet_widths(stack: Stack, tab: Page) -> None:
    offsite = watch_origin(tab, stack.base)
    with _api(stack) as client:
        pid = _new_patient(client, "V-1")
    sid = _stored_session(stack, pid, 40.0)
    sign_in(tab, stack.base)
    for size, name in ((DESKTOP, "16-review-1280"), (TABLET, "16-review-768")):
        tab.set_viewport_size(size)
        tab.goto(stack.url(f"/sessions/{sid}"))
        expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
        for chart in ("review-distance", "review-force", "review-kp"):
            expect(tab.get_by_test_id(chart).locator("canvas")).to_have_count(1)
        expect(tab.get_by_test_id("review-path").locator(".trace").first).to_be_attached()
        expect(tab.get_by_test_id("metrics")).to_contain_text("Typical distance from the path")
        shot(tab, name)
    # The page asked for the overview sized to its column, not a fixed number of points.
    widths = tab.evaluate(
        "performance.getEntriesByType('resource').map((e) => e.name)"
        ".filter((n) => n.includes('/overview?width='))"
    )
    assert widths and all(int(w.split("width=")[1].split("&")[0]) <= 1400 for w in widths)
    assert offsite == []


def test_the_patient_list_leaves_out_sessions_that_never_ran(stack: Stack, tab: Page) -> None:
    """A session prepared and cancelled (or refused by the rig) after the last real one is
    not the patient's "Last session"."""
    from tests.server.insight_sessions import add_rig

    with _api(stack) as client:
        pid = _new_patient(client, "L-9")
    sid = _stored_session(stack, pid, 5.0)
    rig = add_rig(stack.app.state.db)
    with _api(stack) as client:
        created = client.post(
            "/api/sessions", json={"patient_id": pid, "rig_id": rig, "start": False}
        ).json()
        assert client.post(f"/api/sessions/{created['id']}/cancel").status_code == 200
    sign_in(tab, stack.base, path="/patients")
    row = tab.get_by_test_id("patient-table").locator("tr", has_text="L-9")
    expect(row.locator(f"a[href='/sessions/{sid}']")).to_have_count(1)
    expect(row.locator(f"a[href*='{created['id']}']")).to_have_count(0)


def test_a_what_if_on_the_review_page_says_how_far_to_trust_it(stack: Stack, tab: Page) -> None:
    """The review page's what-if replays the stored session with another a_h and shows the
    recorded and predicted figures; when the patient model explains little of the recorded
    force the page says so and the button reads "Adopt anyway"."""
    from controller.law.presets import SIM_DEFAULT

    with _api(stack) as client:
        pid = _new_patient(client, "W-9")
        # With the paper's a (30 1/m²) a 4 cm band moves a_t beyond what this path allows
        # near the arm's reach: the rig would refuse it, and the API says so (never a 500).
        paper = _stored_session(stack, pid, 10.0)
        refused = client.post(f"/api/sessions/{paper}/what-if", json={"a_h": 0.04}, timeout=60)
        assert refused.status_code == 422 and "would refuse" in refused.text, refused.text
    sid = _stored_session(stack, pid, 20.0, SIM_DEFAULT.replace(a_h=0.03).to_dict())
    sign_in(tab, stack.base, path=f"/sessions/{sid}")
    expect(tab.locator("[data-testid=review][data-ready=yes]")).to_be_visible()
    tab.get_by_test_id("what-if-a-h").fill("4")
    tab.get_by_test_id("what-if-run").click()
    table = tab.get_by_test_id("what-if-table")
    answer = tab.get_by_test_id("what-if").locator("[data-testid=what-if-table], [role=alert]")
    expect(answer.first).to_be_visible(timeout=60_000)
    assert table.count() == 1, tab.get_by_test_id("what-if").inner_text()
    caption = table.locator("caption").inner_text()
    assert "a_h 4.0 cm" in caption and "the model explains" in caption, caption
    explained = float(caption.split("the model explains ")[1].split("%")[0])
    weak, adopt = tab.get_by_test_id("what-if-weak"), tab.get_by_test_id("what-if-adopt")
    if explained < 30:
        expect(weak).to_contain_text("rough guide")
        expect(adopt).to_contain_text("Adopt anyway")
    else:
        expect(weak).to_have_count(0)
        expect(adopt).not_to_contain_text("anyway")
    shot(tab, "17-what-if")
