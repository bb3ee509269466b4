"""The FHIR R4 export: a Bundle that validates with the fhir.resources models (R4B, the R4
line), with the Patient, a Procedure per session and an Observation per session metric."""

from __future__ import annotations

from collections import Counter
from typing import Any

from fastapi import FastAPI
from fastapi.testclient import TestClient
from fhir.resources.R4B.bundle import Bundle
from fhir.resources.R4B.observation import Observation
from fhir.resources.R4B.procedure import Procedure

from server.insight.fhir import METRICS, SYSTEM
from tests.server.insight_sessions import EDGE_RIDER, SPIKER, add_patient, store_session


def test_the_bundle_validates_and_has_an_observation_per_metric(
    app: FastAPI, therapist: TestClient
) -> None:
    pid = add_patient(app.state.db)
    first = store_session(app.state.db, pid, EDGE_RIDER, duration=5.0)
    second = store_session(app.state.db, pid, SPIKER, duration=8.0, first_seq=90_000, t0=900.0)
    r = therapist.get(f"/api/patients/{pid}/fhir")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/fhir+json")
    bundle = Bundle.model_validate_json(r.content)  # every resource by its own R4B model
    assert bundle.type == "collection"
    typed = [e.resource for e in bundle.entry or []]
    assert sum(isinstance(x, Procedure) for x in typed) == 2
    assert sum(isinstance(x, Observation) for x in typed) == 2 * len(METRICS)
    entries: list[dict[str, Any]] = r.json()["entry"]
    kinds = Counter(e["resource"]["resourceType"] for e in entries)
    assert kinds["Patient"] == 1 and kinds["Procedure"] == 2 and kinds["CodeSystem"] == 1
    by_type = {k: [e for e in entries if e["resource"]["resourceType"] == k] for k in kinds}
    patient = by_type["Patient"][0]
    assert patient["resource"]["name"][0]["text"] == "Ada Lovelace"
    assert patient["resource"]["identifier"][0]["value"] == "P-77"
    procedures = by_type["Procedure"]
    assert [p["resource"]["identifier"][0]["value"] for p in procedures] == [first, second]
    for p in procedures:
        coding = p["resource"]["code"]["coding"][0]
        assert (coding["system"], coding["code"]) == ("http://snomed.info/sct", "91251008")
        assert p["resource"]["bodySite"][0]["coding"][0]["code"] == "53120007"
        assert p["resource"]["status"] == "completed"
        assert p["resource"]["subject"]["reference"] == patient["fullUrl"]
    observations = [e["resource"] for e in by_type["Observation"]]
    for p in procedures:
        mine = [o for o in observations if o["partOf"][0]["reference"] == p["fullUrl"]]
        codes = {(o["code"]["coding"][0]["system"], o["code"]["coding"][0]["code"]) for o in mine}
        assert codes == {(system, code) for _, system, code, *_ in METRICS}
        for o in mine:
            assert o["status"] == "final" and o["subject"]["reference"] == patient["fullUrl"]
            assert o["valueQuantity"]["system"] == "http://unitsofmeasure.org"

    def values(code: str) -> list[float]:
        return sorted(
            o["valueQuantity"]["value"]
            for o in observations
            if o["code"]["coding"][0]["code"] == code
        )

    assert values("safety-stops") == [0, 1]
    assert all(0 <= v <= 100 for v in values("time-in-hdr"))
    code_system = by_type["CodeSystem"][0]["resource"]
    assert code_system["url"] == SYSTEM
    defined = {c["code"] for c in code_system["concept"]}
    assert defined == {code for _, system, code, *_ in METRICS if system == SYSTEM}


def test_the_fhir_export_is_for_therapists(
    app: FastAPI, therapist: TestClient, engineer: TestClient, admin: TestClient
) -> None:
    pid = add_patient(app.state.db)
    assert engineer.get(f"/api/patients/{pid}/fhir").status_code == 403
    r = admin.get(f"/api/patients/{pid}/fhir")
    Bundle.model_validate_json(r.content)
    kinds = [e["resource"]["resourceType"] for e in r.json()["entry"]]
    assert kinds == ["Patient", "CodeSystem"]
    assert therapist.get("/api/patients/999999/fhir").status_code == 404


def test_the_fhir_export_downloads_as_a_named_json_file(
    app: FastAPI, therapist: TestClient
) -> None:
    """The dashboard's FHIR button downloads a file named after the patient's code (not
    "fhir" with no extension)."""
    pid = add_patient(app.state.db, code="P 7/x")
    r = therapist.get(f"/api/patients/{pid}/fhir")
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/fhir+json"
    assert r.headers["content-disposition"] == 'attachment; filename="patient-P_7_x-fhir.json"'
