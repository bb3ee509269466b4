"""The new-session page's check (``POST /api/exercise-check``): the rig's own check of an
exercise for a patient, without creating anything, a refusal as an answer with the
problem's code, words and numbers; and a session refused for its exercise says the same
in its problem type."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from controller.protocol.messages import EXERCISE_PROBLEMS
from server.rigs.router import PATH_MARGIN_M
from tests.server.test_xy_rig import bridged, tina, wait_until_listed, xy_rig  # noqa: F401
from tests.xyrig import WORKSPACE


def _patient(client: TestClient, code: str = "P-1") -> int:
    stage = client.get("/api/stages").json()[0]["id"]
    body = {"code": code, "name": "Ann", "stage_id": stage}
    pid: int = client.post("/api/patients", json=body).json()["id"]
    return pid


def _check(client: TestClient, pid: int, rig: str = "rig-1", **exercise: Any) -> Any:
    body = {"patient_id": pid, "rig_id": rig, "exercise": exercise}
    response = client.post("/api/exercise-check", json=body)
    assert response.status_code == 200, response.text
    return response.json()


#: (exercise fields, code, a number the answer must carry)
REFUSED: list[tuple[dict[str, Any], str, tuple[str, float]]] = [
    ({"center": [0.0, 0.75]}, "path-outside-reach", ("outside_m", 0.07)),
    ({"size": [0.17, 0.17], "period": 1.0}, "path-too-fast", ("max_m_s", 1.0)),
    ({"period": 0.5}, "period-out-of-range", ("period_s", 0.5)),
    ({"duration": 1.0}, "duration-out-of-range", ("min_s", 2.0)),
    ({"repetitions": 1000, "period": 120.0}, "session-too-long", ("session_s", 120000.0)),
    ({"size": [0.0, 0.1]}, "size-not-positive", ("", 0.0)),
    ({"kind": "spiral"}, "kind-unknown", ("", 0.0)),
]


@pytest.mark.parametrize(("exercise", "code", "number"), REFUSED, ids=[c for _, c, _ in REFUSED])
def test_a_refused_exercise_is_an_answer_with_its_code_words_and_numbers(
    therapist: TestClient, exercise: dict[str, Any], code: str, number: tuple[str, float]
) -> None:
    pid = _patient(therapist)
    out = _check(therapist, pid, **exercise)
    assert out["feasible"] is False and out["checked_against"] == "nominal"
    problem = out["problem"]
    assert problem["code"] == code and problem["title"] == EXERCISE_PROBLEMS[code]
    assert problem["detail"]
    key, value = number
    if key:
        assert problem["values"][key] == pytest.approx(value, abs=2e-3)
    assert therapist.get("/api/sessions").json() == []  # nothing was created


def test_a_feasible_exercise_and_who_may_ask(therapist: TestClient, engineer: TestClient) -> None:
    pid = _patient(therapist)
    assert _check(therapist, pid) == {
        "feasible": True, "problem": None, "checked_against": "nominal",
    }  # fmt: skip
    body = {"patient_id": pid, "rig_id": "rig-1", "exercise": {}}
    assert engineer.post("/api/exercise-check", json=body).status_code == 403
    missing = therapist.post("/api/exercise-check", json=body | {"patient_id": 999_999})
    assert missing.status_code == 422 and "does not exist" in missing.json()["detail"]
    bad = therapist.post("/api/exercise-check", json=body | {"exercise": {"period": "soon"}})
    assert bad.status_code == 422  # not a number at all: the request is malformed


def test_an_xy_rig_is_checked_against_its_rectangle_and_create_says_the_same(
    tina: TestClient,  # noqa: F811
) -> None:
    wait_until_listed(tina)
    pid = _patient(tina, "XY-2")
    r, edge = 0.05, WORKSPACE[1] - PATH_MARGIN_M
    wide = {"kind": "circle", "center": [edge + 0.005 - r, 0.45], "size": [r, r]}
    out = _check(tina, pid, "rig-xy", **wide)
    assert out["checked_against"] == "rig" and out["feasible"] is False
    problem = out["problem"]
    assert problem["code"] == "path-outside-reach"
    assert problem["values"]["shape"] == "rectangle"
    assert problem["values"]["outside_m"] == pytest.approx(0.005, abs=1e-4)
    # Creating it anyway: a 422 of the same problem type, with the same code and numbers.
    body = {"patient_id": pid, "rig_id": "rig-xy", "exercise": wide, "start": False}
    refused = tina.post("/api/sessions", json=body)
    assert refused.status_code == 422
    got = refused.json()
    assert got["type"] == "urn:rehab:problem:path-outside-reach"
    assert got["code"] == "path-outside-reach" and got["values"] == problem["values"]
    inside = {"kind": "circle", "center": [edge - 0.005 - r, 0.45], "size": [r, r]}
    assert _check(tina, pid, "rig-xy", **inside)["feasible"] is True
