"""Compact storage of telemetry: chunks of consecutive samples, compressed column by column.

Codec 1: each column of :data:`~controller.protocol.telemetry.SAMPLE_DTYPE` except ``seq``
(implicit: ``first_seq + i``), with ``t`` stored as float32 offsets from the chunk's ``t0``,
floats quantised to float32 (as on the wire), then *delta-coded* as integers (the bit
patterns of consecutive values differ little) and byte-shuffled before zlib. Lossless with
respect to the frames received, apart from ``t`` (float32 offsets: sub-microsecond within a
chunk). A per-chunk ``summary`` holds every ``SUMMARY_STRIDE``-th sample for fast plots.
"""

from __future__ import annotations

import zlib

import numpy as np
from numpy.typing import NDArray

from controller.protocol.telemetry import COLUMNS, SAMPLE_DTYPE

CODEC = 1
SUMMARY_STRIDE = 20  # one summary sample per 20 ms at 1 kHz
SUMMARY_DTYPE = np.dtype(
    [
        ("seq", "<u8"),
        ("t", "<f8"),
        ("x", "<f4", (2,)),
        ("x_des", "<f4", (2,)),
        ("f_h", "<f4", (2,)),
        ("f_allowed", "<f4", (2,)),
        ("region", "u1"),
        ("sector", "u1"),
        ("k_p", "<f4"),
        ("flags", "<u2"),
    ]
)


def _shuffle(raw: bytes, itemsize: int) -> bytes:
    return np.frombuffer(raw, dtype=np.uint8).reshape(-1, itemsize).T.tobytes()


def _unshuffle(raw: bytes, itemsize: int) -> bytes:
    return np.frombuffer(raw, dtype=np.uint8).reshape(itemsize, -1).T.tobytes()


def _column_bytes(samples: NDArray[np.void], name: str, t0: float) -> tuple[bytes, int]:
    if name == "t":
        column = (samples["t"] - t0).astype("<f4")
    else:
        column = np.ascontiguousarray(samples[name])
    base = column.dtype.base if column.dtype.subdtype is None else column.dtype.subdtype[0]
    itemsize = base.itemsize
    ints = column.view(f"<u{itemsize}") if itemsize > 1 else column.view("u1")
    flat = ints.reshape(ints.shape[0], -1)
    delta = np.empty_like(flat)
    delta[0] = flat[0]
    delta[1:] = flat[1:] - flat[:-1]  # wraps modulo 2^bits: exact inverse by cumsum
    return _shuffle(delta.tobytes(), itemsize), itemsize


def encode_chunk(samples: NDArray[np.void]) -> tuple[bytes, float, float]:
    """``(data, t0, t1)`` for consecutive samples of one session."""
    if samples.size == 0:
        raise ValueError("an empty chunk")
    t0, t1 = float(samples["t"][0]), float(samples["t"][-1])
    parts = [_column_bytes(samples, name, t0)[0] for name in COLUMNS]
    return zlib.compress(b"".join(parts), 6), t0, t1


def decode_chunk(data: bytes, first_seq: int, n: int, t0: float) -> NDArray[np.void]:
    """The samples of a chunk written by :func:`encode_chunk`."""
    raw = zlib.decompress(data)
    out = np.zeros(n, dtype=SAMPLE_DTYPE)
    out["seq"] = np.arange(first_seq, first_seq + n, dtype=np.uint64)
    offset = 0
    for name in COLUMNS:
        field = SAMPLE_DTYPE[name]
        base = np.dtype("<f4") if name == "t" else field.base
        width = int(np.prod(field.shape)) if field.shape else 1
        size = base.itemsize * width * n
        delta = np.frombuffer(
            _unshuffle(raw[offset : offset + size], base.itemsize),
            dtype=f"<u{base.itemsize}" if base.itemsize > 1 else "u1",
        )
        values = np.cumsum(delta.reshape(n, width), axis=0, dtype=delta.dtype).view(base)
        column = values.reshape((n, *field.shape)) if field.shape else values.reshape(n)
        out[name] = column.astype("<f8") + t0 if name == "t" else column
        offset += size
    if offset != len(raw):
        raise ValueError("chunk size does not match its sample count")
    return out


def summarise(samples: NDArray[np.void]) -> bytes:
    """Every ``SUMMARY_STRIDE``-th sample (and the last) of the plot fields, compressed."""
    index = np.arange(0, samples.size, SUMMARY_STRIDE)
    if samples.size and index[-1] != samples.size - 1:
        index = np.append(index, samples.size - 1)
    picked = np.zeros(index.size, dtype=SUMMARY_DTYPE)
    for name in SUMMARY_DTYPE.names or ():
        picked[name] = samples[name][index]
    return zlib.compress(picked.tobytes(), 6)


def read_summary(data: bytes) -> NDArray[np.void]:
    return (
        np.frombuffer(zlib.decompress(data), dtype=SUMMARY_DTYPE)
        if data
        else np.zeros(0, dtype=SUMMARY_DTYPE)
    )
