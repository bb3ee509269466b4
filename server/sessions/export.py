"""A session's telemetry as files: full-rate CSV and Parquet, and a 50 Hz summary CSV.

Every export streams from the stored chunks a page at a time (constant memory whatever the
session's length) and formats whole columns at once with Arrow (no Python loop per cell).
Column names carry their unit (``f_h_0_N``, ``tau_1_Nm``): a spreadsheet or an analysis
tool reads them without this page. Values are SI and as stored: ``t`` the exact float64
stamp, sensor columns their float32 values.
"""

from __future__ import annotations

import io
from collections.abc import Iterator

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.protocol.telemetry import SAMPLE_DTYPE
from server.sessions.models import TelemetryChunk
from server.sessions.store import SUMMARY_DTYPE, SUMMARY_STRIDE, decode_chunk, read_summary

#: Unit suffix of each telemetry field in an export's column names (vectors add _0/_1).
UNITS: dict[str, str] = {
    "seq": "",
    "t": "s",
    "q": "rad",
    "qd": "rad_s",
    "x": "m",
    "x_des": "m",
    "f_h": "N",
    "f_allowed": "N",
    "tau": "Nm",
    "region": "",
    "sector": "",
    "k_p": "N_m",
    "w": "",
    "flags": "",
}

#: Chunks read from the database per page of an export.
PAGE_CHUNKS = 64

#: What each export's column means, for the API's documentation.
COLUMN_HELP = (
    "`seq` (sample number), `t_s` (s since the rig's process started, exact), `q_0_rad, "
    "q_1_rad` (joint angles), `qd_0_rad_s, qd_1_rad_s`, `x_0_m, x_1_m` (hand position in the "
    "rig's base frame), `x_des_0_m, x_des_1_m` (the path's desired point), `f_h_0_N, f_h_1_N` "
    "(the patient's measured force), `f_allowed_0_N, f_allowed_1_N` (the part of it the law "
    "lets act), `tau_0_Nm, tau_1_Nm` (commanded joint torques), `region` (0 H-DR, 1 R-DR, "
    "2 TS-SR, 3 SS-SR), `sector` (0 RR, 1 PR, 2 CR: the interaction controller's sector), "
    "`k_p_N_m` (restoring stiffness applied), `w` (the path's clock rate, 0–1) and `flags` "
    "(bits: 1 guard, 2 torque limit, 4 force limit, 8 stopped, 16 emergency stop, 32 fault, "
    "64 in a session, 128 parameter change fading in)."
)


def column_names(dtype: np.dtype[np.void]) -> list[str]:
    """The export's column names of a record ``dtype``: the field, its index for a vector,
    its unit (``f_h_0_N``)."""
    names: list[str] = []
    for name in dtype.names or ():
        unit = UNITS.get(name, "")
        tail = f"_{unit}" if unit else ""
        shape = dtype[name].shape
        if shape:
            names.extend(f"{name}_{i}{tail}" for i in range(shape[0]))
        else:
            names.append(f"{name}{tail}")
    return names


def to_table(samples: NDArray[np.void]) -> pa.Table:
    """An Arrow table of records (vectors split into one column per component)."""
    columns: list[pa.Array] = []
    dtype = samples.dtype
    for name in dtype.names or ():
        col = samples[name]
        if col.ndim == 2:
            columns.extend(pa.array(np.ascontiguousarray(col[:, i])) for i in range(col.shape[1]))
        else:
            columns.append(pa.array(np.ascontiguousarray(col)))
    return pa.Table.from_arrays(columns, names=column_names(dtype))


def _pages(
    db: Session, session_id: str, column: str
) -> Iterator[list[tuple[int, int, float, bytes]]]:
    """``(first_seq, n, t0, bytes)`` of the chunks' ``column`` (``data`` or ``summary``), in
    order, :data:`PAGE_CHUNKS` rows per query (keyset on ``first_seq``)."""
    after = -1
    field = TelemetryChunk.data if column == "data" else TelemetryChunk.summary
    while True:
        rows = db.execute(
            select(TelemetryChunk.first_seq, TelemetryChunk.n, TelemetryChunk.t0, field)
            .where(TelemetryChunk.session_id == session_id, TelemetryChunk.first_seq > after)
            .order_by(TelemetryChunk.first_seq)
            .limit(PAGE_CHUNKS)
        ).all()
        if not rows:
            return
        yield [(int(r[0]), int(r[1]), float(r[2]), bytes(r[3])) for r in rows]
        after = int(rows[-1][0])


def full_rate(db: Session, session_id: str) -> Iterator[NDArray[np.void]]:
    """The session's samples at full rate, one page of chunks at a time."""
    for page in _pages(db, session_id, "data"):
        parts = [decode_chunk(data, first, n, t0) for first, n, t0, data in page]
        yield np.concatenate(parts) if len(parts) > 1 else parts[0]


def summary_rate(db: Session, session_id: str) -> Iterator[NDArray[np.void]]:
    """The session's 50 Hz summary samples (one per 20 ms), a page of chunks at a time."""
    for page in _pages(db, session_id, "summary"):
        parts = []
        for first, _, _, data in page:
            rows = read_summary(data)  # every SUMMARY_STRIDE-th sample, and the chunk's last
            parts.append(rows[(rows["seq"] - first) % SUMMARY_STRIDE == 0])
        if parts:
            yield np.concatenate(parts)


def csv_stream(batches: Iterator[NDArray[np.void]], dtype: np.dtype[np.void]) -> Iterator[bytes]:
    """CSV bytes: the header (always, even for no samples), then each batch's rows."""
    yield (",".join(column_names(dtype)) + "\n").encode()
    options = pacsv.WriteOptions(include_header=False, batch_size=1 << 16)
    for batch in batches:
        if batch.size == 0:
            continue
        sink = io.BytesIO()
        pacsv.write_csv(to_table(batch), sink, write_options=options)
        yield sink.getvalue()


def full_rate_csv(db: Session, session_id: str) -> Iterator[bytes]:
    """Every stored sample as CSV."""
    return csv_stream(full_rate(db, session_id), SAMPLE_DTYPE)


def summary_csv(db: Session, session_id: str) -> Iterator[bytes]:
    """The 50 Hz summary as CSV (what a spreadsheet wants: 50 rows a second)."""
    return csv_stream(summary_rate(db, session_id), SUMMARY_DTYPE)


def parquet_bytes(db: Session, session_id: str) -> bytes:
    """Every stored sample as one Parquet file (a row group per page of chunks; zstd level
    1, dictionaries only for the small-integer columns: dictionary-encoding the float
    columns made writing seven times slower and the file larger)."""
    sink = io.BytesIO()
    schema = to_table(np.zeros(0, dtype=SAMPLE_DTYPE)).schema
    with pq.ParquetWriter(
        sink,
        schema,
        compression="zstd",
        compression_level=1,
        use_dictionary=["region", "sector", "flags"],
    ) as writer:
        for batch in full_rate(db, session_id):
            writer.write_table(to_table(batch))
    return sink.getvalue()
