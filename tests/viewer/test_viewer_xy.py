"""The 3D view of an xy gantry rig (issue 21): the real server (bridge, viewer) under uvicorn
with a rig that publishes an xy status and its latest state over real Zenoh on loopback. The
scene has the gantry's rectangle, its rails, beam and carriage following the hand, and no arm
links nor annulus, although the latest state still carries link lengths."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from pydantic import SecretStr

from server.app import create_app
from server.settings import Settings
from server.viewer import geometry as g
from server.viewer.router import hub_of, live_view
from tests.server.conftest import SECRET
from tests.viewer.stack import Stack, prepare_database, serve
from tests.viewer.test_viewer_live import Watcher, _ws_url
from tests.waiting import wait_for
from tests.xyrig import WORKSPACE, FakeXYRig, stored_session


@pytest.fixture(scope="module")
def xy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, FakeXYRig]]:
    tmp: Path = tmp_path_factory.mktemp("viewer-xy")
    database_url = f"sqlite:///{tmp / 'viewer.db'}"
    prepare_database(database_url)
    with FakeXYRig() as rig:
        settings = Settings(
            database_url=database_url, secret_key=SecretStr(SECRET), zenoh_connect=[rig.endpoint]
        )
        app = create_app(settings, bridge=True)
        server, thread, url = serve(app)
        hub_of(app).linger_s = 0.5
        try:
            yield Stack(app=app, url=url, rigs={}, server=server), rig
        finally:
            server.should_exit = True
            thread.join(timeout=10.0)
            app.state.db.engine.dispose()


def test_the_rectangle_is_its_four_sides() -> None:
    seg = g.rectangle_segments(WORKSPACE, z=0.0)
    assert seg.shape == (4, 2, 3)
    corners = {tuple(p[:2]) for p in seg.reshape(-1, 3)}
    assert corners == {(-0.25, 0.25), (0.25, 0.25), (0.25, 0.65), (-0.25, 0.65)}
    assert np.all(seg[:, 1] == np.roll(seg[:, 0], -1, axis=0))  # closed, end to start


def test_an_xy_rig_shows_its_rectangle_and_carriages_and_no_arm(
    xy: tuple[Stack, FakeXYRig],
) -> None:
    s, rig = xy
    watcher = Watcher(_ws_url(s, "/viewer/rig-xy"), s.cookie_header("tina"))
    try:
        view = wait_for(lambda: live_view(s.app, "rig-xy"), 30.0)
        wait_for(lambda: view.scene.samples_shown > 10, 30.0)
        scene = view.scene
        assert scene.kinematics == "xy" and scene.gantry == WORKSPACE
        assert scene.arm is None  # the state's (0.4, 0.4) links are not drawn
        nodes = set(view.server.scene._handle_from_node_name)
        assert {"/workspace", "/gantry/rail-near", "/gantry/rail-far", "/gantry/beam"} <= nodes
        assert "/arm/base" not in nodes and "/arm/upper/link" not in nodes
        assert not scene._upper.visible  # nor the elbow
        outline = view.server.scene._handle_from_node_name["/workspace"]
        drawn = np.asarray(outline.points).reshape(-1, 3)[:, :2]
        assert drawn.min(axis=0) == pytest.approx([-0.25, 0.25], abs=1e-6)
        assert drawn.max(axis=0) == pytest.approx([0.25, 0.65], abs=1e-6)

        def carriage_at_hand() -> bool:
            state = view.latest
            c = scene._carriage.position
            return state is not None and np.hypot(c[0] - state.x[0], c[1] - state.x[1]) < 0.02

        # the carriage follows the hand round the circle (two different places)
        first = wait_for(lambda: carriage_at_hand() and tuple(scene._carriage.position), 10.0)
        wait_for(
            lambda: (
                carriage_at_hand()
                and np.hypot(*(np.subtract(scene._carriage.position, first)[:2])) > 0.05
            ),
            10.0,
        )
        assert scene._beam.position[0] == pytest.approx(scene._carriage.position[0], abs=0.02)
    finally:
        watcher.close()
    assert rig.statuses > 0


def test_a_stored_session_of_an_xy_rig_replays_with_its_gantry(
    xy: tuple[Stack, FakeXYRig],
) -> None:
    s, _ = xy
    with s.sign_in("tina") as client:
        stage = client.get("/api/stages").json()[0]["id"]
        r = client.post("/api/patients", json={"code": "XY-R", "name": "Rex", "stage_id": stage})
        pid = r.json()["id"]
    sid = stored_session(s.app, pid)
    watcher = Watcher(_ws_url(s, f"/viewer/session/{sid}"), s.cookie_header("tina"))
    try:
        view = wait_for(lambda: hub_of(s.app).views.get(f"session:{sid}"), 30.0)
        playback = wait_for(lambda: next(iter(view.playbacks.values()), None), 30.0)
        assert view.rec.gantry == WORKSPACE
        scene = playback.scene
        assert scene.kinematics == "xy" and scene.gantry == WORKSPACE and scene.arm is None
        nodes = set(playback.client.scene._handle_from_node_name)
        assert "/gantry/beam" in nodes and "/arm/base" not in nodes
    finally:
        watcher.close()


def test_a_replay_after_a_restart_still_draws_the_gantry(xy: tuple[Stack, FakeXYRig]) -> None:
    """The bridge keeps what the rig is in its row (Rig.health["geometry"]); a server that no
    longer hears the rig (here: a second app on the same database, without a bridge) replays
    an xy session with its rectangle, not an arm fitted to the carriages."""
    from server.rigs.models import Rig
    from server.viewer.router import load_recording

    s, _ = xy

    def recorded() -> dict[str, object] | None:
        with s.app.state.db.sessions() as db:
            row = db.get(Rig, "rig-xy")
            geometry = row.health.get("geometry") if row is not None and row.health else None
            return geometry if isinstance(geometry, dict) else None

    geometry = wait_for(recorded, 30.0)
    assert geometry["kinematics"] == "xy" and geometry["workspace"] == list(WORKSPACE)
    with s.sign_in("tina") as client:
        stage = client.get("/api/stages").json()[0]["id"]
        r = client.post("/api/patients", json={"code": "XY-S", "name": "Sam", "stage_id": stage})
        pid = r.json()["id"]
    sid = stored_session(s.app, pid)
    with s.app.state.db.writer() as db:  # a two-link rig, as its row records it
        db.add(Rig(id="rig-two", health={"geometry": {"kinematics": "two-link"}}))
        db.commit()
    other = stored_session(s.app, pid, rig="rig-two")
    restarted = create_app(s.app.state.settings, bridge=False)
    try:
        assert restarted.state.bridge is None
        assert load_recording(restarted, sid).gantry == WORKSPACE
        assert load_recording(restarted, other).gantry is None
    finally:
        restarted.state.db.engine.dispose()
