"""Telemetry chunks: codec 2 within half a quantisation step of every column (metrics and
CSV unchanged within stated tolerances), NaN/inf kept bit for bit, codec-1 chunks still
decode (also from the database), compactness, summaries; ingest bookkeeping."""

from __future__ import annotations

import base64
import math
import uuid
import warnings
import zlib
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from numpy.typing import NDArray

from controller.analysis.metrics import session_metrics
from controller.arm.planar2 import TwoLinkParams
from controller.protocol import telemetry as tm
from controller.protocol.ranges import merge, subtract
from controller.protocol.telemetry import COLUMNS, SAMPLE_DTYPE
from server.bridge.ingest import SessionTrack
from server.db import Database
from server.sessions import export
from server.sessions.service import load_samples
from server.sessions.store import (
    CODEC,
    STEPS,
    SUMMARY_STRIDE,
    chunk_codec,
    decode_chunk,
    encode_chunk,
    encode_chunk_v1,
    read_summary,
    summarise,
)
from tests.server.conftest import migrate

FLOATS = [name for name in COLUMNS if SAMPLE_DTYPE[name].base.kind == "f"]
INTS = [name for name in COLUMNS if SAMPLE_DTYPE[name].base.kind == "u"]


def recorded(n: int, seed: int = 0) -> np.ndarray:
    """Samples of a 1 kHz run: smooth motion with sensor noise."""
    rng = np.random.default_rng(seed)
    t = 12.0 + np.arange(n) * 1e-3
    s = np.zeros(n, dtype=SAMPLE_DTYPE)
    s["seq"] = 5000 + np.arange(n)
    s["t"] = t
    phase = 0.8 * t
    s["q"] = np.column_stack([0.5 + 0.2 * np.sin(phase), 1.9 + 0.1 * np.cos(phase)])
    s["qd"] = np.column_stack([0.16 * np.cos(phase), -0.08 * np.sin(phase)]) + rng.normal(
        0, 2e-3, (n, 2)
    )
    s["x"] = np.column_stack([0.1 * np.cos(phase), 0.45 + 0.1 * np.sin(phase)])
    s["x_des"] = s["x"] + 0.01
    s["f_h"] = rng.normal(0, 0.3, (n, 2))
    s["f_allowed"] = s["f_h"] * 0.5
    s["tau"] = rng.normal(0, 0.2, (n, 2))
    s["region"] = (np.arange(n) // 700) % 2
    s["sector"] = rng.integers(0, 3, n)
    s["k_p"] = 50.0 + np.sin(phase)
    s["w"] = 1.0
    s["flags"] = 64
    return s


def round_trip(s: NDArray[np.void], size: int = 500) -> NDArray[np.void]:
    """``s`` through codec 2 in chunks of ``size`` samples, as the bridge stores it."""
    parts = []
    for lo in range(0, s.size, size):
        chunk = s[lo : lo + size]
        data, t0, _ = encode_chunk(chunk)
        parts.append(decode_chunk(data, int(chunk["seq"][0]), chunk.size, t0, codec=CODEC))
    return np.concatenate(parts)


def assert_within_half_a_step(back: NDArray[np.void], s: NDArray[np.void]) -> None:
    """Every finite value within half its column's step (``t`` also within float64
    rounding of ``t_ref + i·P``), integers exact, every non-finite value bit for bit."""
    assert np.array_equal(back["seq"], s["seq"])
    for name in INTS:
        assert np.array_equal(back[name], s[name]), name
    for name in FLOATS:
        a, b = s[name], back[name]
        assert b.dtype == a.dtype
        finite = np.isfinite(a)
        assert np.array_equal(a[~finite].view(f"u{a.itemsize}"), b[~finite].view(f"u{a.itemsize}"))
        err = np.abs(b[finite].astype(np.float64) - a[finite].astype(np.float64))
        slack = 8 * np.spacing(np.abs(a[finite])) if name == "t" else 0.0
        assert np.all(err <= 2.0 ** STEPS[name] / 2 + slack), (name, float(err.max()))


def test_codec_2_keeps_every_column_within_half_its_step_and_is_compact() -> None:
    s = recorded(1000)
    data, t0, t1 = encode_chunk(s)
    assert chunk_codec(data) == CODEC == 2
    back = decode_chunk(data, int(s["seq"][0]), s.size, t0)
    assert_within_half_a_step(back, s)
    assert np.all(np.abs(back["t"] - s["t"]) <= 2 * np.spacing(s["t"]))  # nominal stamps
    assert (t0, t1) == (s["t"][0], s["t"][-1])
    per_sample = (len(data) + len(summarise(s))) / s.size
    assert per_sample <= 24.0
    assert len(data) < len(encode_chunk_v1(s)) / 2


def test_the_csv_of_a_stored_session_is_the_recorded_one_to_half_a_step() -> None:
    s = recorded(50, seed=3)
    text = b"".join(export.csv_stream(iter([round_trip(s)]), SAMPLE_DTYPE)).decode()
    header, *body = [line.split(",") for line in text.strip().split("\n")]
    fields = {label: export.column_names(SAMPLE_DTYPE).index(label) for label in header}
    assert len(body) == s.size
    for row, sample in zip(body, s, strict=True):
        for name in SAMPLE_DTYPE.names or ():
            shape = SAMPLE_DTYPE[name].shape
            for j in range(shape[0]) if shape else [None]:
                unit = export.UNITS[name]
                label = name + (f"_{j}" if j is not None else "") + (f"_{unit}" if unit else "")
                value = float(row[fields[label]])
                original = float(sample[name][j] if j is not None else sample[name])
                step = 0.5 if name in ("seq", *INTS) else 2.0 ** STEPS[name]
                assert abs(value - original) <= step / 2 + 1e-6 * abs(original), label


@st.composite
def realistic(draw: st.DrawFn) -> NDArray[np.void]:
    """A chunk as a rig may record it: any length, clock origin, rate and jitter, motion
    amplitude and speed, sensor noise, and now and then a sensor fault (NaN, inf)."""
    n = draw(st.integers(1, 2000))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    period = draw(st.sampled_from([1e-3, 2.5e-4, 1e-2]))
    jitter = draw(st.sampled_from([0.0, 1e-6, 5e-5]))
    t = draw(st.floats(0.0, 1e6)) + np.arange(n) * period + rng.normal(0, jitter, n)
    amp, rate = draw(st.floats(0.0, 0.3)), draw(st.floats(0.0, 20.0))
    noise = draw(st.floats(0.0, 5.0))
    phase = rate * (t - t[0]) + draw(st.floats(0.0, 6.3))
    s = np.zeros(n, dtype=SAMPLE_DTYPE)
    s["seq"] = draw(st.integers(0, 2**40)) + np.arange(n)
    s["t"] = t
    s["q"] = np.column_stack([0.5 + amp * np.sin(phase), 1.9 + amp * np.cos(phase)])
    s["qd"] = amp * rate * np.column_stack([np.cos(phase), -np.sin(phase)])
    s["qd"] += rng.normal(0, 0.002, (n, 2))
    s["x"] = np.column_stack([amp * np.cos(phase), 0.45 + amp * np.sin(phase)])
    s["x_des"] = s["x"] + rng.normal(0, 0.01, 2)
    s["f_h"] = 10 * amp * np.column_stack([np.sin(phase), np.cos(phase)])
    s["f_h"] += rng.normal(0, noise, (n, 2))
    s["f_allowed"] = s["f_h"] * rng.uniform(0, 1, (n, 1))
    s["tau"] = rng.normal(0, 0.2 + noise, (n, 2)).clip(-40, 40)
    s["region"] = rng.integers(0, 4, n)
    s["sector"] = rng.integers(0, 3, n)
    s["k_p"] = rng.uniform(0, 2000) + np.sin(phase)
    s["w"] = np.clip(0.5 + np.sin(phase), 0, 1)
    s["flags"] = rng.integers(0, 256, n)
    if draw(st.booleans()):  # a sensor fault: a run of NaN or inf in one column
        name = draw(st.sampled_from(FLOATS))
        lo = draw(st.integers(0, n - 1))
        column = s[name].reshape(n, -1)
        column[lo : lo + draw(st.integers(1, 50)), 0] = draw(
            st.sampled_from([math.nan, math.inf, -math.inf])
        )
    return s


@settings(max_examples=60, deadline=None)
@given(realistic())
def test_any_realistic_chunk_comes_back_within_half_a_step(s: NDArray[np.void]) -> None:
    data, t0, _ = encode_chunk(s)
    assert_within_half_a_step(decode_chunk(data, int(s["seq"][0]), s.size, t0), s)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 300).flatmap(
        lambda n: hnp.arrays(np.uint8, (n, SAMPLE_DTYPE.itemsize), elements=st.integers(0, 255))
    )
)
def test_any_bit_pattern_is_kept_within_half_a_step_or_exactly(raw: NDArray[np.uint8]) -> None:
    """Arbitrary bytes as samples: every NaN payload, infinity, subnormal and huge value."""
    s = np.ascontiguousarray(raw).view(SAMPLE_DTYPE).reshape(-1).copy()
    s["seq"] = np.arange(s.size)
    data, t0, _ = encode_chunk(s)
    assert_within_half_a_step(decode_chunk(data, 0, s.size, t0), s)


def test_non_finite_values_are_escapes_kept_bit_for_bit() -> None:
    s = recorded(600)
    quiet_nan = np.array([0x7FC00001], dtype="<u4").view("<f4")[0]  # a NaN with a payload
    s["q"][100:160, 0] = np.nan  # an encoder fault
    s["f_h"][5, 1], s["f_h"][6, 1] = np.inf, -np.inf
    s["tau"][0, 0] = quiet_nan  # the very first sample
    s["x"][599, 1] = 1e30  # finite but beyond the fixed-point range
    s["t"][300] = np.nan
    data, t0, _ = encode_chunk(s)
    back = decode_chunk(data, int(s["seq"][0]), s.size, t0)
    assert_within_half_a_step(back, s)
    assert back["tau"][0, 0].view("<u4") == 0x7FC00001 and back["x"][599, 1] == 1e30
    assert np.isnan(back["t"][300]) and back["t"][301] == s["t"][301]
    plain = encode_chunk(recorded(600))[0]
    assert len(data) < len(plain) + 600  # the escapes cost a few bytes each


# A chunk written by codec 1 (git e07fe8d, before codec 2) of :func:`frozen_samples`.
CODEC_1_CHUNK = base64.b64decode(
    "eJzNlr9vEmEYxx+QNkpo6vuGpFQjIamxdrC5BqNGKaCTP1pNNxM7OeBEKRAd7MAlhsGBDpaltVv/Axm8W6ppcTCBwYmBRWhCB5Y3MQ6kF17f9+VKW3uQo76Dn+fe7z3f53kP7t7cmxwk4Pb3j5ubN+afcuZ/Tl6b7MJSfS2/xo48YHj/plgsfnrZ4dnMSfy+DvBOvR8OBAJXLnYYOX+SIVcHuAv2CK6mcunVFIt0jutfzrpqOUcoBIdbMgN+AZUZkYjc3yuXH1cfVeNVpnmhPM+blWo8P2i3VPK0PK19Njw+oTz3mZXWvm/QbmnO2Xa2D9hwuoTy3GVW2geuQbuz2/ypKX92EMpzMCs8HbQbG8OA7uFv6Dnaw3W0x/Q1SqIUTqIkTplZCp3DGtKRjnWksXGoOq8e8xqG2GcDjA9G3Hhh3DLjqnH5VFwwcrYCGj+oSp/Qm3SGXjJjjI6cCjcdthUQviP1/XP7l/ASSrDBQuixHCfMLGH2LKtmp1OtZLcMmTHRdFCZEQrL3b9BCMIr9oqW2RkgJsEFmQModev/6L4WSIwAmVPSJEoapKAIR9KKcCSmCEeiinAEFOFIQ7G+7kuEbTqaoQ6xFzN8G3IndmmGt0A45oWjGRCOna2v+9/XrxCVu37bktcPwO0GyGZXVnZ3d3Y2Nmq1er0mmJpKMpaXD/Uo0zRd1zQr1TSASgWg2fR6fzPW1992WVyc7YG/DwATW6q6sDA9fZ0xPu7tMjrq7sFQH0ANhWx+mZwZh2XR0bZzyL6Xh84+OI54IPuPbaLanBexOS96ttvoyR9Ur/7X"
)


def frozen_samples() -> NDArray[np.void]:
    """40 samples from arithmetic only (the same on every platform)."""
    n = 40
    i = np.arange(n, dtype=np.float64)
    s = np.zeros(n, dtype=SAMPLE_DTYPE)
    s["seq"] = 7000 + np.arange(n)
    s["t"] = 30.0 + i * 1e-3
    s["q"] = np.column_stack([0.5 + 1e-4 * i, 1.9 - 2e-4 * i])
    s["qd"] = np.column_stack([0.1 + 1e-3 * (i % 3), -0.2 + 1e-3 * (i % 5)])
    s["x"] = np.column_stack([0.01 * i * 1e-2, 0.45 - 3e-5 * i])
    s["x_des"] = s["x"] + 0.01
    s["f_h"] = np.column_stack([0.25 * (i % 7) - 0.7, 1.5 - 0.125 * (i % 4)])
    s["f_allowed"] = s["f_h"] * 0.5
    s["tau"] = np.column_stack([0.01 * i, -0.02 * i])
    s["region"] = (np.arange(n) // 20) % 2
    s["sector"] = np.arange(n) % 3
    s["k_p"] = 50.0 + 0.5 * i
    s["w"] = 1.0
    s["flags"] = 64
    return s


def test_a_codec_1_chunk_of_an_older_version_still_decodes() -> None:
    s = frozen_samples()
    assert chunk_codec(CODEC_1_CHUNK) == 1
    back = decode_chunk(CODEC_1_CHUNK, 7000, 40, 30.0, codec=1)
    for name in COLUMNS:
        if name == "t":
            assert np.max(np.abs(back["t"] - s["t"])) < 1e-6
        else:
            assert np.array_equal(back[name], s[name]), name
    assert np.array_equal(back["seq"], s["seq"])
    assert encode_chunk_v1(s) == CODEC_1_CHUNK  # the codec-1 writer kept for this test
    with pytest.raises(ValueError, match="codec 2"):
        decode_chunk(CODEC_1_CHUNK, 7000, 40, 30.0, codec=2)


def test_old_and_new_chunks_of_one_session_read_back_from_the_database(database_url: str) -> None:
    from server.patients.models import Patient
    from server.rigs.models import Rig
    from server.sessions.models import TelemetryChunk, TherapySession
    from server.stages.models import Stage

    migrate(database_url)
    db = Database(database_url)
    old, new = frozen_samples(), recorded(700)
    new["seq"] = 7040 + np.arange(new.size)
    new["t"] = 30.04 + np.arange(new.size) * 1e-3
    sid = str(uuid.uuid4())
    with db.writer() as s:
        stage = Stage(code="C", name="codec", params={"a_h": 0.03})
        s.add_all([stage, Rig(id="rig-codec")])
        s.flush()
        patient = Patient(code="CODEC", name="codec", stage_id=stage.id)
        s.add(patient)
        s.flush()
        s.add(TherapySession(id=sid, patient_id=patient.id, rig_id="rig-codec", exercise={},
                             params={}, state="completed", first_seq=7000))  # fmt: skip
        s.flush()
        old_summary = zlib.compress(read_summary(summarise(old)).tobytes(), 6)  # as codec 1
        s.add(TelemetryChunk(session_id=sid, first_seq=7000, last_seq=7039, n=40, t0=30.0,
                             t1=30.039, codec=1, data=CODEC_1_CHUNK,
                             summary=old_summary))  # fmt: skip
        data, t0, t1 = encode_chunk(new)
        s.add(TelemetryChunk(session_id=sid, first_seq=7040, last_seq=7739, n=700, t0=t0,
                             t1=t1, codec=CODEC, data=data, summary=summarise(new)))  # fmt: skip
        s.commit()
    with db.sessions() as s:
        back = load_samples(s, sid)
        rows = list(s.scalars(select_chunks(sid)))
        assert [r.codec for r in rows] == [1, 2]
        summaries = np.concatenate([read_summary(r.summary) for r in rows])
    db.engine.dispose()
    assert back.size == 740 and np.array_equal(back["seq"], np.arange(7000, 7740))
    assert np.array_equal(back["x"][:40], old["x"])
    assert_within_half_a_step(back[40:], new)
    assert summaries["seq"][0] == 7000 and summaries["seq"][-1] == 7739


def select_chunks(sid: str) -> Any:
    from sqlalchemy import select

    from server.sessions.models import TelemetryChunk

    return (
        select(TelemetryChunk)
        .where(TelemetryChunk.session_id == sid)
        .order_by(TelemetryChunk.first_seq)
    )


#: How far the metrics of a stored session may be from those of the recorded one: what a
#: clinician reads (work to mJ, fractions to 0.1 %, SPARC to 1e-3), the errors to √2 steps of
#: x (85 nm). Counts, gaps, stops, faults, repetitions and region time must be equal.
METRIC_TOLERANCE = {
    "duration_s": 1e-6,
    "gap_s": 1e-6,
    "time_fraction": 1e-6,
    "rms_error_m": 1e-7,
    "max_error_m": 1e-7,
    "work_patient_J": 1e-3,
    "work_patient_raw_J": 1e-3,
    "work_robot_J": 1e-3,
    "work_robot_positive_J": 1e-3,
    "work_robot_negative_J": 1e-3,
    "sector_fraction": 1e-3,
    "speed_tracking_rms_m_s": 1e-4,
    "smoothness_sparc": 1e-3,
}


def assert_metrics_close(a: Any, b: Any, key: str = "") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            assert_metrics_close(a[k], b[k], key or k)
    elif isinstance(a, list):
        assert len(a) == len(b)
        for u, v in zip(a, b, strict=True):
            assert_metrics_close(u, v, key)
    elif isinstance(a, float) and key in METRIC_TOLERANCE:
        assert abs(a - b) <= METRIC_TOLERANCE[key], (key, a, b)
    else:
        assert a == b, (key, a, b)


@pytest.fixture(scope="module")
def simulated() -> NDArray[np.void]:
    """A recorded simulated session: the compiled simulator, a tremor patient, 15 s."""
    from server.demo import simulated_samples

    samples: NDArray[np.void] = simulated_samples("tremor", 0.03, 15.0, first_seq=100)
    return samples


@pytest.mark.parametrize("arm", [None, TwoLinkParams()], ids=["finite-differences", "jacobian"])
def test_metrics_of_a_stored_simulated_session_equal_the_recorded_ones(
    simulated: NDArray[np.void], arm: TwoLinkParams | None
) -> None:
    back = round_trip(simulated)
    assert_within_half_a_step(back, simulated)
    exercise = {"kind": "circle", "period": 8.0}
    events = [{"kind": "safety_stop", "detail": "test"}]
    a = session_metrics(simulated, exercise=exercise, events=events, arm=arm)
    assert_metrics_close(a, session_metrics(back, exercise=exercise, events=events, arm=arm))
    assert a["samples"] == simulated.size and a["repetitions_completed"] >= 1
    assert a["work_patient_J"] != 0.0 and a["smoothness_sparc"] < 0.0  # non-trivial figures


def test_metrics_with_a_sensor_fault_are_kept(simulated: NDArray[np.void]) -> None:
    s = simulated.copy()
    s["qd"][2000:2300] = np.nan
    s["f_h"][5000, 0] = np.inf
    back = round_trip(s)
    a, b = session_metrics(s), session_metrics(back)
    assert a["nonfinite_samples"] == 301
    assert_metrics_close(a, b)


def test_a_coarser_step_would_be_caught(
    simulated: NDArray[np.void], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tolerances can fail: forces stored to 0.5 N move the work beyond 1 mJ."""
    import server.sessions.store as store

    monkeypatch.setitem(store.STEPS, "f_allowed", -1)
    a, b = session_metrics(simulated), session_metrics(round_trip(simulated))
    with pytest.raises(AssertionError):
        assert_metrics_close(a, b)


def test_every_column_has_a_step() -> None:
    assert set(STEPS) == set(COLUMNS)


def test_summary_keeps_every_stride_and_the_last() -> None:
    s = recorded(1001)
    summary = read_summary(summarise(s))
    assert summary["seq"][0] == s["seq"][0] and summary["seq"][-1] == s["seq"][-1]
    assert np.all(np.diff(summary["seq"][:-1].astype(int)) == SUMMARY_STRIDE)


def test_csv_has_a_column_per_component() -> None:
    s = recorded(3)
    text = b"".join(export.csv_stream(iter([s]), SAMPLE_DTYPE)).decode()
    header, *rows = [line.split(",") for line in text.strip().split("\n")]
    assert header[:4] == ["seq", "t_s", "q_0_rad", "q_1_rad"]
    assert all(len(r) == len(header) for r in rows) and len(rows) == 3
    assert rows[0][0] == str(s["seq"][0])


def test_interval_arithmetic() -> None:
    assert merge([(5, 9), (1, 3), (4, 4), (20, 30)]) == [(1, 9), (20, 30)]
    assert subtract((0, 100), [(10, 20), (50, 100)]) == [(0, 9), (21, 49)]
    assert subtract((0, 10), []) == [(0, 10)]
    assert subtract((0, 10), [(0, 10)]) == []


def test_track_detects_gaps_and_deduplicates() -> None:
    s = recorded(3000)
    track = SessionTrack("s", "r", first_seq=int(s["seq"][0]))
    track.add(s[:1000])
    track.add(s[1500:3000])
    track.add(s[900:1100])  # a duplicate overlap
    assert track.missing(settle=0) == [(int(s["seq"][1100]), int(s["seq"][1499]))]
    chunks = track.peek_chunks(400)
    assert track.stored_count() == 0 and track.pending_count() == 2600  # kept until stored
    assert track.peek_chunks(400)[0].size == chunks[0].size  # a failed write: the same again
    for c in chunks:
        assert np.all(np.diff(c["seq"].astype(int)) == 1) and c.size <= 400
    track.commit(chunks)
    assert track.stored_count() == 2600 and track.pending_count() == 0
    track.add(s[1100:1500])
    track.last_seq = int(s["seq"][-1])
    track.commit(track.peek_chunks(1000))
    assert track.complete() and track.contiguous_upto() == track.last_seq


def test_a_stop_flag_ends_the_session_at_that_sample() -> None:
    s = recorded(3000)
    s["flags"][2000:] |= tm.FLAG_STOPPED  # the rig stopped and went on recording idle samples
    track = SessionTrack("s", "r", first_seq=int(s["seq"][0]))
    assert track.add(s[:1500]) is None and not track.ended
    assert track.add(s[1500:]) == int(s["seq"][2000])
    assert track.last_seq == int(s["seq"][2000])
    track.commit(track.peek_chunks(1000))
    assert track.stored_count() == 2001 and track.complete()


def test_memory_is_bounded_and_what_is_dropped_becomes_a_gap() -> None:
    s = recorded(3000)
    track = SessionTrack("s", "r", first_seq=int(s["seq"][0]))
    track.add(s)
    chunks = track.peek_chunks(1000, max_pending=1000)
    assert sum(c.size for c in chunks) == 1000 and track.dropped_from_memory == 2000
    track.commit(chunks)
    assert track.missing(settle=0) == [(int(s["seq"][0]), int(s["seq"][1999]))]


@pytest.mark.parametrize(
    "t",
    [[-1.7e308, 0.0, 1.7e308, 1.75e308], [-1.7e308, 0.0, 1.7e308]],
    ids=["grid-overflows", "period-overflows"],
)
def test_a_grid_beyond_float64_decodes_without_warnings(t: list[float]) -> None:
    """Stamps so far apart that the grid ``t_ref + i·P`` is not finite (``i·P`` overflows;
    or ``P``, the mean of two middle steps, is inf and ``0·P`` NaN): ``t`` is escaped, comes
    back bit for bit, and neither the encoder nor the decoder warns."""
    s = recorded(len(t))
    s["t"] = t
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        data, t0, _ = encode_chunk(s)
        back = decode_chunk(data, int(s["seq"][0]), s.size, t0)
    assert_within_half_a_step(back, s)
    assert back["t"].tolist() == s["t"].tolist()


def test_a_chunk_row_defaults_to_the_codec_that_is_written(database_url: str) -> None:
    from server.ingest_bench import seed_sessions
    from server.sessions.models import TelemetryChunk

    migrate(database_url)
    db = Database(database_url)
    ((_, sid),) = seed_sessions(db, 1)
    s = recorded(10)
    data, t0, t1 = encode_chunk(s)
    with db.writer() as session:  # no codec given: the column's default
        session.add(TelemetryChunk(session_id=sid, first_seq=5000, last_seq=5009, n=10,
                                   t0=t0, t1=t1, data=data))  # fmt: skip
        session.commit()
    with db.sessions() as session:
        row = session.scalars(select_chunks(sid)).one()
        assert row.codec == CODEC == chunk_codec(row.data)
        back = load_samples(session, sid)
    db.engine.dispose()
    assert_within_half_a_step(back, s)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 40).flatmap(
        lambda n: hnp.arrays(np.int64, (n, 3), elements=st.integers(-(2**50), 2**50))
    )
)
def test_the_delta_of_every_stream_is_its_order_s_delta_and_inverts(k: NDArray[np.int64]) -> None:
    """The encoder's all-streams-at-once deltas equal the one-stream reference of the
    order it chose, which the decoder's :func:`_undelta` inverts exactly."""
    from server.sessions.store import _delta, _deltas, _undelta

    d, orders = _deltas(k)
    for s, order in enumerate(orders.tolist()):
        assert np.array_equal(d[:, s], _delta(k[:, s].copy(), order))
        assert np.array_equal(_undelta(d[:, s].copy(), order), k[:, s])
