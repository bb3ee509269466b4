"""What-if replay: the fitted patient model, the replay through the API (in the worker
process, on the real database), its bounds, and adopting its a_h."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from controller.analysis.metrics import session_metrics
from controller.law.presets import STAGE_PRESETS
from controller.protocol.messages import Exercise
from controller.sim.scenarios import simulate
from controller.sim.telemetry import samples_from_sim
from server.insight import worker
from server.insight.whatif import compare, fit_patient
from tests.server.insight_jobs import loaded_job, slow_job, spin_job
from tests.server.insight_sessions import EDGE_RIDER, add_patient, add_rig, store_session

#: Tolerance of the replay with the session's own a_h: time in H-DR within 5 points and
#: RMS error within 15 % of the recording.
HDR_TOLERANCE = 0.05
RMS_TOLERANCE = 0.15


def test_the_prediction_at_a_wider_a_h_matches_the_true_patient_there() -> None:
    """In simulation the truth is known: fit the edge rider at a_h = 2 cm, predict 3 cm, and
    compare with the same patient simulated at 3 cm."""
    ex = Exercise(duration=30.0)
    law = STAGE_PRESETS[2].params  # a_h = 2 cm
    samples = samples_from_sim(
        simulate(law, ex.path(), EDGE_RIDER, duration=30.0, seed=3, friction=None)
    )
    fit = fit_patient(samples, ex)
    assert fit.r2 > 0.9
    assert fit.model.stiffness > 50.0  # the pull toward the path is found
    own = compare(fit, law)
    rec = own["recorded"]
    assert abs(own["predicted"]["time_fraction"]["H-DR"] - rec["time_fraction"]["H-DR"]) <= (
        HDR_TOLERANCE
    )
    assert own["predicted"]["rms_error_m"] == pytest.approx(rec["rms_error_m"], rel=RMS_TOLERANCE)
    wider = law.replace(a_h=0.03)
    truth = session_metrics(
        samples_from_sim(
            simulate(wider, ex.path(), EDGE_RIDER, duration=30.0, seed=3, friction=None)
        )
    )
    predicted = compare(fit, wider, rec)["predicted"]
    assert predicted["time_fraction"]["H-DR"] == pytest.approx(
        truth["time_fraction"]["H-DR"], abs=0.08
    )
    assert predicted["time_fraction"]["H-DR"] > rec["time_fraction"]["H-DR"] + 0.08


def test_replay_with_its_own_a_h_reproduces_the_recorded_time_in_band(
    app: FastAPI, therapist: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, a_h=0.02, duration=30.0)
    r = therapist.post(f"/api/sessions/{sid}/what-if", json={"a_h": 0.02})
    assert r.status_code == 200, r.text
    body = r.json()
    rec, pre = body["recorded"], body["predicted"]
    assert 0.3 < rec["time_fraction"]["H-DR"] < 0.9  # the patient rides the edge
    assert abs(pre["time_fraction"]["H-DR"] - rec["time_fraction"]["H-DR"]) <= HDR_TOLERANCE
    assert pre["rms_error_m"] == pytest.approx(rec["rms_error_m"], rel=RMS_TOLERANCE)
    assert body["fit"]["force_r2"] > 0.9
    assert body["original"]["a_h"] == pytest.approx(0.02)
    assert body["window"]["duration_s"] == pytest.approx(30.0, abs=0.1)


def test_a_wider_a_h_predicts_more_time_in_hdr_for_a_patient_who_rides_the_edge(
    app: FastAPI, therapist: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, a_h=0.02, duration=30.0)
    same = therapist.post(f"/api/sessions/{sid}/what-if", json={"a_h": 0.02}).json()
    wider = therapist.post(f"/api/sessions/{sid}/what-if", json={"a_h": 0.03})
    assert wider.status_code == 200, wider.text
    hdr_same = same["predicted"]["time_fraction"]["H-DR"]
    hdr_wider = wider.json()["predicted"]["time_fraction"]["H-DR"]
    assert hdr_wider > hdr_same + 0.08
    assert wider.json()["recorded"] == same["recorded"]
    assert wider.json()["timing"]["fit_cached"] is True


def test_adopting_a_what_if_is_the_audited_a_h_change_with_the_what_if_as_reason(
    app: FastAPI, therapist: TestClient, admin: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, a_h=0.02, duration=10.0)
    url = f"/api/sessions/{sid}/what-if/adopt"
    refused = therapist.post(url, json={"a_h": 0.03})
    assert refused.status_code == 409 and "run it first" in refused.text
    assert therapist.post(f"/api/sessions/{sid}/what-if", json={"a_h": 0.03}).status_code == 200
    assert therapist.post(url, json={"a_h": 0.025}).status_code == 409  # not the one tried
    r = therapist.post(url, json={"a_h": 0.03, "reason": "agreed with the patient"})
    assert r.status_code == 200, r.text
    assert therapist.get(f"/api/patients/{pid}").json()["a_h"] == pytest.approx(0.03)
    audit = admin.get(f"/api/audit?entity=patient&entity_id={pid}").json()
    change = next(a for a in audit if a["action"] == "parameter_changed")
    assert "what-if on session" in change["reason"] and "agreed" in change["reason"]
    assert change["new"]["a_h"] == pytest.approx(0.03)


def test_what_if_refusals_are_clear_4xx(
    app: FastAPI, therapist: TestClient, engineer: TestClient
) -> None:
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, duration=5.0)
    url = f"/api/sessions/{sid}/what-if"
    assert engineer.post(url, json={"a_h": 0.03}).status_code == 403
    bad = therapist.post(url, json={"a_h": 5.0})
    assert bad.status_code == 422 and "a_h" in bad.text
    assert therapist.post(url, json={"a_h": "wide"}).status_code == 422
    assert therapist.post(url, json={"stage_id": 999}).status_code == 422
    assert therapist.post(url, json={"a_h": 0.03, "x": 1}).status_code == 422
    missing = "/api/sessions/00000000-0000-0000-0000-000000000000/what-if"
    assert therapist.post(missing, json={"a_h": 0.03}).status_code == 404
    created = therapist.post(
        "/api/sessions", json={"patient_id": pid, "rig_id": add_rig(app.state.db), "start": False}
    ).json()
    busy = therapist.post(f"/api/sessions/{created['id']}/what-if", json={"a_h": 0.03})
    assert busy.status_code == 409 and "created" in busy.text


def test_the_pool_runs_one_job_per_user_and_one_on_the_server() -> None:
    pool = worker.ReplayPool(cpu_s=30.0, wall_s=60.0)
    try:
        results: list[object] = []
        first = threading.Thread(target=lambda: results.append(pool.run("tina", slow_job, 3.0)))
        first.start()
        deadline = time.monotonic() + 30.0
        while "tina" not in pool._users and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(worker.UserBusyError):
            pool.run("tina", slow_job, 0.0)
        with pytest.raises(worker.BusyError):
            pool.run("theo", slow_job, 0.0)
        first.join()
        assert results == [{"slept": 3.0}]
        assert pool.run("theo", slow_job, 0.0) == {"slept": 0.0}
    finally:
        pool.shutdown()


def test_a_job_over_its_cpu_or_wall_budget_is_ended_and_the_next_one_runs() -> None:
    # generous wall time: on a busy machine a new worker takes long to start
    pool = worker.ReplayPool(cpu_s=1.0, wall_s=120.0)
    try:
        with pytest.raises(worker.OverrunError):
            pool.run("tina", spin_job, 30.0)
        assert pool.run("tina", slow_job, 0.0) == {"slept": 0.0}
        pool.wall_s = 1.0
        with pytest.raises(worker.OverrunError, match="longer than"):
            pool.run("tina", slow_job, 10.0)
    finally:
        pool.shutdown()


def test_a_prestarted_worker_is_warm_before_its_first_job() -> None:
    pool = worker.ReplayPool(cpu_s=120.0, wall_s=300.0)
    try:
        starting = pool.prestart()
        assert starting is not None
        assert pool.prestart() is None  # one worker
        starting.join(timeout=300.0)
        warmed = pool.warmed(timeout=300.0)
        assert warmed is not None and warmed["cpu_s"] > 0.0, "the warm-up did not finish"
        names = ["server.insight.whatif", "controller.sim.loop", "server.db", "sqlalchemy"]
        assert pool.run("tina", loaded_job, names) == dict.fromkeys(names, True)
    finally:
        pool.shutdown()


def test_the_open_loop_force_of_a_replay_is_the_fitted_models() -> None:
    """The compiled open-loop force (tangent table, drift, tremor, events) equals the
    model's vectorised one."""
    ex = Exercise(duration=20.0)
    fit = fit_patient(
        samples_from_sim(
            simulate(STAGE_PRESETS[2].params, ex.path(), EDGE_RIDER, duration=20.0, friction=None)
        ),
        ex,
    )
    rng = np.random.default_rng(3)
    events_t = np.sort(rng.uniform(2.0, 18.0, 12))
    model = replace(
        fit.model,
        tremor=(5.5, 1.2, -0.4, 0.3, 0.9),
        event_t=np.concatenate([[1.0], events_t, events_t[-1:]]),  # a repeated time too
        event_f=rng.normal(0.0, 5.0, (14, 2)),
    )
    t = np.arange(0.0, 20.0, 1e-3)
    phi, _, _ = ex.path().phase(t)
    np.testing.assert_allclose(model.open_loop_fast(t, phi), model.open_loop(t, phi), atol=1e-6)


def test_an_emergency_stop_pressed_by_a_person_is_not_a_recorded_safety_stop(
    app: FastAPI, therapist: TestClient
) -> None:
    """The therapist pressed the emergency stop 6 s into the session: the recording shows an
    emergency stop, not a safety stop a wider band could have avoided (it read "safety stop:
    recorded yes, predicted no"); the replay has no one to press it."""
    pid = add_patient(app.state.db)
    sid = store_session(app.state.db, pid, EDGE_RIDER, a_h=0.02, duration=10.0, estop_at=6.0)
    r = therapist.post(f"/api/sessions/{sid}/what-if", json={"a_h": 0.03}, timeout=120)
    assert r.status_code == 200, r.text
    recorded, predicted = r.json()["recorded"], r.json()["predicted"]
    assert recorded["emergency_stop"] is True and recorded["safety_stop"] is False, recorded
    assert recorded["stopped_at_s"] is not None
    assert predicted["emergency_stop"] is False
