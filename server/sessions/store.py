"""Compact storage of telemetry: chunks of consecutive samples, compressed column by column.

Every chunk records the codec that wrote it (``telemetry_chunks.codec``, and in its bytes);
:func:`decode_chunk` reads both codecs, :func:`encode_chunk` writes :data:`CODEC`.

Codec 2 (written since 2026-12): each column is stored at the precision the quantity truly
has (:data:`STEPS`), as fixed-point integers ``k = round(v / 2**e)`` (a power-of-two step,
so ``k · 2**e`` is exact in float32 and the round-trip error is at most half a step); ``t``
as integer residuals (step ``2**e`` s) from ``t_ref + i · P`` with ``P`` the chunk's nominal
period (a rig stamping ``k · dt`` has residuals 0: ``t`` comes back within float64
rounding). Each stream (a component of a column) is then delta-coded to the order 0, 1 or 2
that makes it smallest (white sensor noise: 0; smooth positions: 2), zig-zag-mapped to
unsigned integers of the fewest bytes that hold them, byte-shuffled, and all streams are
compressed in one zstandard frame. A NaN, an infinity or a value too large for the integers
is an *escape*: the stream repeats the previous value there and the exact float bits are
stored beside (index, bits), so they come back bit for bit. Layout::

    magic   4s   b"RHC\\x02"
    n       u32  samples
    t_ref   f8   s, the first finite t (0 if none)
    period  f8   s, the nominal period P (median of the positive intervals, in whole ns
                 when it is; 0 if none)
    streams u8   number of streams S (20)
    S ×     i1 e (step 2**e), u1 delta order, u1 bytes per value
    zstd frame of: every stream's shuffled values, in order; then per stream
                   u32 escapes, u32 indices, raw values (f4; f8 for t)

Codec 1 (before): float32 bit patterns, delta-coded, byte-shuffled, zlib 6; ``t`` as
float32 offsets from ``t0``. Still decoded. A per-chunk ``summary`` holds every
``SUMMARY_STRIDE``-th sample for fast plots (zlib for codec 1, zstandard for codec 2).
"""

from __future__ import annotations

import struct
import threading
import zlib
from typing import Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from controller.protocol.telemetry import COLUMNS, SAMPLE_DTYPE

CODEC = 2
CODECS = (1, 2)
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

#: Codec 2: the step of each column as a power-of-two exponent ``e`` (step ``2**e`` in the
#: column's unit). Why each (docs/server.md, "Telemetry storage"):
STEPS: dict[str, int] = {
    "t": -20,  # s: 0.95 µs, below the loop's jitter; nominal k·dt stamps within float64 rounding
    "q": -20,  # rad: 0.95 µrad, below a 22-bit encoder count (1.5 µrad); ≤ 0.8 µm at the hand
    "qd": -14,  # rad/s: 61 µrad/s, 1/30 of the velocity estimate's noise (2 mrad/s)
    "x": -24,  # m: 60 nm, two float32 ulps at 0.45 m: computed, smooth (+0.9 B a sample vs µm)
    "x_des": -24,  # m: the same, so the tracking error x − x_des keeps float32 precision
    "f_h": -7,  # N: 7.8 mN, the resolution of a 6-axis F/T sensor of ±150 N (~10 mN)
    "f_allowed": -7,  # N: the same as the force it is computed from
    "tau": -10,  # N·m: 0.98 mN·m, a 16-bit current command over ±40 N·m (1.2 mN·m)
    "region": 0,  # code 0..3, exact
    "sector": 0,  # code 0..2, exact
    "k_p": -8,  # N/m: 3.9 mN/m, 0.4 mN of force at 0.1 m, far below f_h's step
    "w": -16,  # 1: 1.5e-5 of a weight in [0, 1]
    "flags": 0,  # bits, exact
}

_MAGIC2 = b"RHC\x02"
_HEAD2 = struct.Struct("<4sIddB")
_STREAM2 = struct.Struct("<bBB")
_LIMIT = float(2**52)  # |k| above this is an escape (keeps order-2 deltas within int64)
_ZSTD_LEVEL = 3  # measured: python -m server.ingest_bench --codec-table-only
_local = threading.local()


def _zstd() -> tuple[zstandard.ZstdCompressor, zstandard.ZstdDecompressor]:
    """This thread's zstandard contexts (they are not shared between threads)."""
    pair: tuple[zstandard.ZstdCompressor, zstandard.ZstdDecompressor] | None = getattr(
        _local, "zstd", None
    )
    if pair is None or getattr(_local, "level", None) != _ZSTD_LEVEL:
        pair = (zstandard.ZstdCompressor(level=_ZSTD_LEVEL), zstandard.ZstdDecompressor())
        _local.zstd, _local.level = pair, _ZSTD_LEVEL
    return pair


def _streams() -> list[tuple[str, int]]:
    """``(column, component)`` of every stream in codec-2 order (component −1: a scalar)."""
    out: list[tuple[str, int]] = []
    for name in COLUMNS:
        shape = SAMPLE_DTYPE[name].shape
        out.extend([(name, j) for j in range(shape[0])] if shape else [(name, -1)])
    return out


_STREAMS = _streams()


# ----------------------------------------------------------------------------- codec 1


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


def encode_chunk_v1(samples: NDArray[np.void]) -> bytes:
    """Codec 1 bytes of a chunk (kept to test that old chunks still decode)."""
    t0 = float(samples["t"][0])
    parts = [_column_bytes(samples, name, t0)[0] for name in COLUMNS]
    return zlib.compress(b"".join(parts), 6)


def _decode_v1(data: bytes, first_seq: int, n: int, t0: float) -> NDArray[np.void]:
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


# ----------------------------------------------------------------------------- codec 2


def _nominal_period(t: NDArray[np.float64]) -> float:
    steps = np.diff(t)
    steps = steps[np.isfinite(steps) & (steps > 0.0)]
    if not steps.size:
        return 0.0
    half = steps.size // 2  # the median as np.median has it, without its overhead
    if steps.size % 2:
        median = float(np.partition(steps, half)[half])
    else:
        middle = np.partition(steps, (half - 1, half))[half - 1 : half + 1]
        median = float(middle.sum() / 2)
    if median > 1e6:  # no rig's period; only whole-ns periods are rounded to that number
        return median
    grid = round(median * 1e9) / 1e9
    return grid if grid > 0.0 and abs(grid - median) <= 1e-12 * median else median


def _groups() -> list[tuple[int, int, np.dtype[Any], np.dtype[Any]]]:
    """Runs of streams of one type lying side by side in a record: ``(first stream,
    streams, type, view)``, ``view`` a dtype that reads the run as one ``(n, streams)``
    array of the records (no copy), so that each run is quantised in one step."""
    runs: list[list[Any]] = []
    for s, (name, j) in enumerate(_STREAMS):
        field = SAMPLE_DTYPE.fields[name]  # type: ignore[index]
        base, offset = field[0].base, int(field[1]) + max(j, 0) * field[0].base.itemsize
        last = runs[-1] if runs else None
        if last is not None and last[2] == base and last[4] + last[1] * base.itemsize == offset:
            last[1] += 1
        else:
            runs.append([s, 1, base, None, offset])
    out = []
    for first, count, base, _, offset in runs:
        view = np.dtype(
            {"names": ["v"], "formats": [(base, (count,))], "offsets": [offset],
             "itemsize": SAMPLE_DTYPE.itemsize}
        )  # fmt: skip
        out.append((first, count, base, view))
    return out


_GROUPS = _groups()
_NO_ESCAPES = struct.pack("<I", 0)
_LAYOUT2 = struct.Struct("<" + _STREAM2.format.lstrip("<") * len(_STREAMS))


def _quantise(
    samples: NDArray[np.void], t_ref: float, period: float
) -> tuple[NDArray[np.int64], dict[int, tuple[NDArray[np.int64], bytes]]]:
    """The (n, S) fixed-point integers of every stream and the escapes ``(indices, raw
    bytes)`` of the streams that have any; an escaped entry repeats the stream's previous
    value."""
    n = samples.size
    k = np.empty((n, len(_STREAMS)), dtype=np.int64)
    escapes: dict[int, tuple[NDArray[np.int64], bytes]] = {}
    index = np.arange(n)
    scales = np.array([2.0 ** -STEPS[name] for name, _ in _STREAMS])  # STEPS read now
    for first, count, base, view in _GROUPS:
        values = samples.view(view)["v"]  # (n, count), a view of the records
        part = slice(first, first + count)
        if base.kind == "u":
            k[:, part] = values
            continue
        if base.itemsize == 8:  # t: residuals from the nominal grid
            grid = (t_ref + index * period)[:, None]
            scaled = (values - grid) * scales[part]
            bad = ~(np.abs(scaled) <= _LIMIT)  # NaN, ±inf, too large
            # ... and any stamp the decoder's float64 sum would not bring back within half
            # a step (a huge grid beside a small stamp loses the residual's last bits)
            with np.errstate(invalid="ignore", over="ignore"):
                back = grid + np.rint(scaled) / scales[part]
                slack = 0.5 / scales[part] + 8.0 * np.spacing(np.abs(values))
                bad |= ~(np.abs(back - values) <= slack)
        else:
            scaled = values * scales[part]  # float32 → float64, exactly
            bad = ~(np.abs(scaled) <= _LIMIT)  # NaN, ±inf, too large
        k[:, part] = np.rint(scaled)  # bad entries are replaced below
        if not bad.any():
            continue
        for c in np.flatnonzero(bad.any(axis=0)):
            column, wrong = values[:, c], bad[:, c]
            where = np.flatnonzero(wrong)
            escapes[first + int(c)] = (where, np.ascontiguousarray(column[where]).tobytes())
            good = np.where(wrong, 0, index)
            np.maximum.accumulate(good, out=good)  # the last good index so far
            filled = np.where(wrong[good], 0.0, scaled[good, c])  # none good yet: 0
            k[:, first + int(c)] = np.rint(filled)
    return k, escapes


def _delta(k: NDArray[np.int64], order: int) -> NDArray[np.int64]:
    """``k`` with its ``order``-th differences from index ``order`` on (the first values
    kept as they are), so that :func:`_undelta` inverts it exactly."""
    out = k
    for m in range(1, order + 1):
        prev, out = out, out.copy()
        out[m:] -= prev[m - 1 : -1]
    return out


def _undelta(d: NDArray[np.int64], order: int) -> NDArray[np.int64]:
    out = d
    for m in range(order, 0, -1):
        out = out.copy()
        out[m - 1 :] = np.cumsum(out[m - 1 :], dtype=np.int64)
    return out


def _deltas(k: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.intp]]:
    """Per stream, the delta of order 0, 1 or 2 with the smallest sum of magnitudes (from
    the third sample on, where all three are differences of the same kind), and the orders:
    what :func:`_delta` gives for each stream's order, computed once for all streams."""
    d1 = k[1:] - k[:-1]  # order 1 from index 1 on
    d2 = d1[1:] - d1[:-1]  # order 2 from index 2 on
    cost = np.stack([np.sum(np.abs(d.astype(np.float64)), axis=0) for d in (k[2:], d1[1:], d2)])
    orders = np.argmin(cost, axis=0)
    out = k.copy()
    one, two = orders == 1, orders == 2
    if one.any():
        out[1:, one] = d1[:, one]
    if two.any():
        out[1, two] = d1[0, two]
        out[2:, two] = d2[:, two]
    return out, orders


def _encode_v2(samples: NDArray[np.void]) -> bytes:
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite values are escapes
        return _encode_v2_values(samples)


def _encode_v2_values(samples: NDArray[np.void]) -> bytes:
    n = samples.size
    t = samples["t"]
    finite = t[np.isfinite(t)]
    t_ref = float(finite[0]) if finite.size else 0.0
    period = _nominal_period(t)
    k, escapes = _quantise(samples, t_ref, period)
    d, orders = _deltas(k)
    z = ((d[1:] << 1) ^ (d[1:] >> 63)).view(np.uint64)  # zig-zag: small magnitudes first
    top = z.max(axis=0) if n > 1 else np.zeros(len(_STREAMS), dtype=np.uint64)
    widths = np.where(top < 1 << 8, 1, np.where(top < 1 << 16, 2, np.where(top < 1 << 32, 4, 8)))
    planes: list[Any] = [b""] * len(_STREAMS)
    for width in (1, 2, 4, 8):  # the streams of one width byte-shuffled at once
        cols = np.flatnonzero(widths == width)
        if cols.size:
            values = z[:, cols].astype(f"<u{width}").reshape(-1).view(np.uint8)
            shuffled = np.ascontiguousarray(
                values.reshape(n - 1, cols.size, width).transpose(1, 2, 0)
            )
            for i, s in enumerate(cols.tolist()):
                planes[s] = shuffled[i]
    layout = np.empty((len(_STREAMS), 3), dtype=np.int64)
    layout[:, 0] = [STEPS[name] for name, _ in _STREAMS]
    layout[:, 1], layout[:, 2] = orders, widths
    head = [
        _HEAD2.pack(_MAGIC2, n, t_ref, period, len(_STREAMS)),
        _LAYOUT2.pack(*layout.ravel().tolist()),
    ]
    body: list[Any] = [d[0].astype("<i8").tobytes(), *planes]  # first values, then the rest
    for s in range(len(_STREAMS)):
        escaped = escapes.get(s)
        if escaped is None:
            body.append(_NO_ESCAPES)
        else:
            where, raw = escaped
            body.append(struct.pack("<I", where.size))
            body.append(where.astype("<u4").tobytes() + raw)
    return b"".join(head) + _zstd()[0].compress(b"".join(body))


def _decode_v2(data: bytes, first_seq: int, n: int) -> NDArray[np.void]:
    magic, count, t_ref, period, streams = _HEAD2.unpack_from(data, 0)
    if magic != _MAGIC2 or count != n or streams != len(_STREAMS):
        raise ValueError(f"codec-2 chunk of {count} samples, {streams} streams; expected {n}")
    offset = _HEAD2.size
    layout = [_STREAM2.unpack_from(data, offset + s * _STREAM2.size) for s in range(streams)]
    raw = _zstd()[1].decompress(data[offset + streams * _STREAM2.size :])
    out = np.zeros(n, dtype=SAMPLE_DTYPE)
    out["seq"] = np.arange(first_seq, first_seq + n, dtype=np.uint64)
    index = np.arange(n)
    first = np.frombuffer(raw, dtype="<i8", count=streams)
    pos = 8 * streams
    values: list[NDArray[np.float64] | NDArray[np.int64]] = []
    for s, (exponent, order, width) in enumerate(layout):
        size = (n - 1) * width
        planes = np.frombuffer(raw, dtype=np.uint8, count=size, offset=pos)
        pos += size
        z = np.ascontiguousarray(planes.reshape(width, n - 1).T).view(f"<u{width}")[:, 0]
        z64 = z.astype(np.uint64)
        d = np.empty(n, dtype=np.int64)
        d[0] = first[s]
        d[1:] = (z64 >> np.uint64(1)).view(np.int64) ^ -(z64 & np.uint64(1)).view(np.int64)
        k = _undelta(d, order)
        values.append(k * 2.0**exponent if exponent else k)
    for s, (name, j) in enumerate(_STREAMS):
        (count,) = struct.unpack_from("<I", raw, pos)
        pos += 4
        column = values[s]
        if name == "t":
            # Where the grid is not finite (an absurd t_ref or P: overflow, 0·inf) the
            # encoder escaped t, as its grid was the same: those entries are replaced by their
            # exact bits below.
            with np.errstate(over="ignore", invalid="ignore"):
                column = t_ref + index * period + column
        if count:
            where = np.frombuffer(raw, dtype="<u4", count=count, offset=pos).astype(np.int64)
            pos += 4 * count
            base = np.dtype("<f8") if name == "t" else SAMPLE_DTYPE[name].base
            exact = np.frombuffer(raw, dtype=base, count=count, offset=pos)
            pos += base.itemsize * count
            column = column.astype(base)
            column[where] = exact
        if j < 0:
            out[name] = column
        else:
            out[name][:, j] = column
    if pos != len(raw):
        raise ValueError("chunk size does not match its sample count")
    return out


# ----------------------------------------------------------------------------- API


def encode_chunk(samples: NDArray[np.void]) -> tuple[bytes, float, float]:
    """``(data, t0, t1)`` for consecutive samples of one session, in codec :data:`CODEC`."""
    if samples.size == 0:
        raise ValueError("an empty chunk")
    t0, t1 = float(samples["t"][0]), float(samples["t"][-1])
    return _encode_v2(samples), t0, t1


def chunk_codec(data: bytes) -> int:
    """The codec a chunk's bytes were written with (codec 1 is a zlib stream)."""
    return 2 if data[:4] == _MAGIC2 else 1


def decode_chunk(
    data: bytes, first_seq: int, n: int, t0: float, codec: int | None = None
) -> NDArray[np.void]:
    """The samples of a chunk of either codec (``codec``, when given, is checked against
    the chunk's own bytes); ``t0`` is the chunk's first time (s), used by codec 1."""
    found = chunk_codec(data)
    if codec is not None and codec != found:
        raise ValueError(f"chunk recorded as codec {codec} holds codec-{found} bytes")
    if found == 2:
        return _decode_v2(data, first_seq, n)
    return _decode_v1(data, first_seq, n, t0)


def summarise(samples: NDArray[np.void]) -> bytes:
    """Every ``SUMMARY_STRIDE``-th sample (and the last) of the plot fields, compressed."""
    index = np.arange(0, samples.size, SUMMARY_STRIDE)
    if samples.size and index[-1] != samples.size - 1:
        index = np.append(index, samples.size - 1)
    picked = np.zeros(index.size, dtype=SUMMARY_DTYPE)
    for name in SUMMARY_DTYPE.names or ():
        picked[name] = samples[name][index]
    return _zstd()[0].compress(picked.tobytes())


def read_summary(data: bytes) -> NDArray[np.void]:
    """The summary of a chunk of either codec (zstandard frame or zlib stream)."""
    if not data:
        return np.zeros(0, dtype=SUMMARY_DTYPE)
    if data[:4] == zstandard.FRAME_HEADER:
        raw = _zstd()[1].decompress(data)
    else:
        raw = zlib.decompress(data)
    return np.frombuffer(raw, dtype=SUMMARY_DTYPE)
