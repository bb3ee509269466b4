"""Stored sessions made by the simulator, for the insight tests and benchmark: the
simulator's samples go through the store's own chunk codec into the database, its stop
becomes the rig's ``safety_stop`` event, and the session's metrics are computed by the
sessions service, as for a session a rig recorded."""

from __future__ import annotations

from dataclasses import replace
from datetime import timedelta
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.law import LawParams
from controller.law.presets import STAGE_PRESETS
from controller.protocol.messages import Exercise
from controller.protocol.telemetry import FLAG_ESTOP
from controller.sim import patients as pt
from controller.sim.scenarios import simulate
from controller.sim.telemetry import samples_from_sim, stop_index
from server.db import Database, utcnow
from server.patients.models import Patient
from server.sessions import service
from server.sessions.models import SessionEvent, SessionState, TelemetryChunk
from server.sessions.store import CODEC, encode_chunk, summarise
from server.stages.models import Stage

#: A patient who rides the edge of a 2 cm free band: pulls toward their own idea of the
#: path, 2.2 cm off it in a fixed direction and a little late.
EDGE_RIDER = pt.IntentFollowing(strength=150.0, damping=5.0, lag=0.1, offset=(0.022, 0.0))
CHUNK = 1000
#: A stored emergency stop (``store_session(estop_at=…)``): the rig's second report, motor
#: power removed, this long after the press (s), and the speed it says it braked to (m/s).
ESTOP_POWER_OFF_S = 0.4
ESTOP_BRAKED_M_S = 0.011


def add_chunks(db: Any, session_id: str, samples: NDArray[np.void], size: int = CHUNK) -> None:
    """Add ``samples`` to the database session ``db`` as the stored chunks (``size`` samples
    each, the current codec, with their summaries) of session ``session_id``."""
    for i in range(0, samples.size, size):
        chunk = samples[i : i + size]
        data, c0, c1 = encode_chunk(chunk)
        db.add(
            TelemetryChunk(
                session_id=session_id,
                first_seq=int(chunk["seq"][0]),
                last_seq=int(chunk["seq"][-1]),
                n=int(chunk.size),
                t0=c0,
                t1=c1,
                codec=CODEC,
                data=data,
                summary=summarise(chunk),
            )
        )


def add_rig(db: Database, rig_id: str = "rig-x") -> str:
    """A rig the server knows (as if its controller had connected once), for sessions that
    are prepared on it without starting."""
    from server.rigs.models import Rig

    with db.sessions() as s:
        if s.get(Rig, rig_id) is None:
            s.add(Rig(id=rig_id))
            s.commit()
    return rig_id


def add_patient(db: Database, code: str = "P-77", name: str = "Ada Lovelace") -> int:
    """A patient at stage S3 (2 cm free band) (the stages are seeded first if missing)."""
    from server.bootstrap import ensure_reference_data

    ensure_reference_data(db)
    with db.sessions() as s:
        stage = next(st for st in s.query(Stage).all() if st.code == "S3")
        patient = Patient(code=code, name=name, stage_id=stage.id, affected_side="left")
        s.add(patient)
        s.commit()
        return int(patient.id)


def store_session(
    db: Database,
    patient_id: int,
    model: pt.PatientModel,
    *,
    a_h: float = 0.02,
    duration: float = 30.0,
    seed: int = 0,
    params: LawParams | None = None,
    t0: float = 50.0,
    first_seq: int = 50_000,
    user: str = "tina",
    exercise: Exercise | None = None,
    estop_at: float | None = None,
) -> str:
    """Simulate ``model`` for ``duration`` s on the default circle and store it as an ended
    session of ``patient_id`` (rig time from ``t0``, ``seq`` from ``first_seq``). With
    ``estop_at`` (s from the first sample) a person pressed the emergency stop then: the
    samples from there carry the e-stop flag and the rig's ``emergency_stop`` event."""
    ex = exercise or Exercise(duration=duration)
    law = (params or STAGE_PRESETS[2].params).replace(a_h=a_h)
    result = simulate(law, ex.path(), model, duration=duration, seed=seed, friction=None)
    samples = samples_from_sim(result, t0=t0, first_seq=first_seq)
    stop = stop_index(result)
    if estop_at is not None:
        stop = int(np.searchsorted(samples["t"] - t0, estop_at))
        samples["flags"][stop:] |= FLAG_ESTOP
        result = replace(result, stop_reason="emergency stop")
    with db.sessions() as s:
        patient = s.get(Patient, patient_id)
        assert patient is not None
        row = service.create_session(s, patient, "rig-sim", ex, law.to_dict(), user)
        ended = utcnow()
        row.state = (SessionState.STOPPED if stop is not None else SessionState.COMPLETED).value
        row.reason = result.stop_reason if stop is not None else "completed"
        row.started_at = ended - timedelta(seconds=duration)
        row.ended_at = ended
        row.first_seq, row.last_seq = first_seq, first_seq + samples.size - 1
        add_chunks(s, row.id, samples)
        reports = [(stop, "safety_stop", result.stop_reason)] if stop is not None else []
        if estop_at is not None and stop is not None:  # the press, then the power removed
            later = min(stop + round(ESTOP_POWER_OFF_S / result.dt), samples.size - 1)
            reports = [
                (stop, "emergency_stop", "emergency stop (category 1)"),
                (later, "emergency_stop", f"braked to {ESTOP_BRAKED_M_S} m/s; motor power removed"),
            ]
        for i, kind, detail in reports:
            s.add(
                SessionEvent(
                    session_id=row.id,
                    rig_id="rig-sim",
                    kind=kind,
                    seq=int(samples["seq"][i]),
                    t=float(samples["t"][i]),
                    detail=detail,
                    snapshot={"state": "stopped" if kind == "safety_stop" else "estop"},
                )
            )
        s.commit()
        service.finalise_session(s, row.id)
        s.commit()
        return str(row.id)


#: A patient whose arm jerks 4 s into the exercise: a 250 N, 0.3 s spike across the path
#: drives the hand into SS-SR (one safety stop).
SPIKER = pt.Composite(
    (pt.IntentFollowing(lag=0.2), pt.Spike(time=4.0, duration=0.3, magnitude=250.0))
)
