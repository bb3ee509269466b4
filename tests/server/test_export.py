"""Session exports (issue 23): full-rate CSV and Parquet streamed from the stored chunks, a
50 Hz summary CSV, units in the column names; every value equal to what is stored, on a
real database (SQLite file, and PostgreSQL when configured)."""

from __future__ import annotations

import csv
import io

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI

from controller.protocol.telemetry import SAMPLE_DTYPE
from server.sessions import export, service
from server.sessions.store import SUMMARY_DTYPE
from tests.server.insight_sessions import EDGE_RIDER, add_patient, store_session


def _stored(app: FastAPI, sid: str) -> np.ndarray:
    with app.state.db.sessions() as s:
        return np.concatenate(list(service.iter_chunks(s, sid)))


def _session(app: FastAPI, seconds: float = 5.0) -> str:
    db = app.state.db
    return store_session(db, add_patient(db), EDGE_RIDER, duration=seconds)


def test_column_names_carry_their_units() -> None:
    names = export.column_names(SAMPLE_DTYPE)
    assert names[:4] == ["seq", "t_s", "q_0_rad", "q_1_rad"]
    assert {"f_h_0_N", "f_allowed_1_N", "tau_1_Nm", "k_p_N_m", "region", "flags"} <= set(names)
    assert len(names) == 21  # 2 scalars, 7 vectors of 2, 5 scalars


@pytest.mark.parametrize("page", [64, 2])  # one page, and the keyset paging across pages
def test_the_full_rate_csv_is_every_stored_sample(
    app: FastAPI, page: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(export, "PAGE_CHUNKS", page)
    sid = _session(app)
    stored = _stored(app, sid)
    with app.state.db.sessions() as s:
        text = b"".join(export.full_rate_csv(s, sid)).decode()
    rows = list(csv.reader(io.StringIO(text)))
    header, body = rows[0], rows[1:]
    assert header == export.column_names(SAMPLE_DTYPE)
    assert len(body) == stored.size == 5000
    seq = np.array([int(r[0]) for r in body])
    np.testing.assert_array_equal(seq, stored["seq"])
    t = np.array([float(r[header.index("t_s")]) for r in body])
    np.testing.assert_array_equal(t, stored["t"])  # the exact float64 stamp
    f = np.array([float(r[header.index("f_h_1_N")]) for r in body], dtype=np.float32)
    np.testing.assert_array_equal(f, stored["f_h"][:, 1])  # float32 round-trips
    flags = np.array([int(r[header.index("flags")]) for r in body])
    np.testing.assert_array_equal(flags, stored["flags"])


def test_the_parquet_file_holds_the_same_columns(app: FastAPI) -> None:
    sid = _session(app)
    stored = _stored(app, sid)
    with app.state.db.sessions() as s:
        table = pq.read_table(io.BytesIO(export.parquet_bytes(s, sid)))
    assert table.column_names == export.column_names(SAMPLE_DTYPE)
    assert table.num_rows == stored.size
    np.testing.assert_array_equal(table["t_s"].to_numpy(), stored["t"])
    np.testing.assert_array_equal(table["tau_0_Nm"].to_numpy(), stored["tau"][:, 0])
    assert table.schema.field("tau_0_Nm").type == "float"  # float32, as stored
    assert table.schema.field("region").type == "uint8"


def test_the_summary_csv_has_fifty_rows_a_second(app: FastAPI) -> None:
    sid = _session(app, seconds=4.0)
    with app.state.db.sessions() as s:
        rows = list(csv.reader(io.StringIO(b"".join(export.summary_csv(s, sid)).decode())))
    assert rows[0] == export.column_names(SUMMARY_DTYPE)
    assert "x_des_1_m" in rows[0] and "qd_0_rad_s" not in rows[0]
    assert len(rows) - 1 == 4000 // 20
    t = np.array([float(r[1]) for r in rows[1:]])
    np.testing.assert_allclose(np.diff(t), 0.02, atol=1e-6)


def test_a_session_without_samples_exports_its_header(app: FastAPI) -> None:
    with app.state.db.sessions() as s:
        assert b"".join(export.full_rate_csv(s, "no-such-session")).decode().count("\n") == 1
        table = pq.read_table(io.BytesIO(export.parquet_bytes(s, "no-such-session")))
    assert table.num_rows == 0 and table.num_columns == 21
