"""Versioned, columnar binary telemetry frames: several control samples per message.

Layout (little-endian)::

    magic   4s   b"RHTF"
    version u8   FRAME_VERSION
    flags   u8   reserved, 0
    n       u16  samples in the frame (1..MAX_SAMPLES)
    seq0    u64  sequence number of the first sample; sample i has seq0 + i
    rig     u8 length + utf-8
    session u8 length + utf-8 (empty when no session is running)
    columns one after another, in :data:`COLUMNS` order, each ``n`` values of its dtype
            (a field of shape (2,) is stored as its n×2 array, row-major)

76 bytes per sample plus a header of about 20 bytes plus the two ids. Only this module
packs or unpacks these bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from controller.protocol.errors import ProtocolError

MAGIC = b"RHTF"
FRAME_VERSION = 1
MAX_SAMPLES = 1000
_HEADER = struct.Struct("<4sBBHQ")

#: Per-sample fields. ``seq`` is implicit on the wire (``seq0 + i``).
SAMPLE_DTYPE = np.dtype(
    [
        ("seq", "<u8"),
        ("t", "<f8"),  # s since the rig process started
        ("q", "<f4", (2,)),  # rad
        ("qd", "<f4", (2,)),  # rad/s
        ("x", "<f4", (2,)),  # m, hand position
        ("x_des", "<f4", (2,)),  # m, desired point at the exercise time
        ("f_h", "<f4", (2,)),  # N, measured human force
        ("f_allowed", "<f4", (2,)),  # N, force the law lets act on the patient
        ("tau", "<f4", (2,)),  # N·m, commanded torque
        ("region", "u1"),  # 0 H-DR, 1 R-DR, 2 TS-SR, 3 SS-SR
        ("sector", "u1"),  # 0 RR, 1 PR, 2 CR
        ("k_p", "<f4"),  # N/m, applied stiffness κ
        ("w", "<f4"),  # weight w, also the exercise clock rate
        ("flags", "<u2"),  # FLAG_* bits
    ]
)
COLUMNS = tuple(name for name in SAMPLE_DTYPE.names or () if name != "seq")


def _record_struct(dtype: np.dtype[np.void]) -> struct.Struct:
    """A :class:`struct.Struct` with exactly the byte layout of one ``dtype`` record (packed,
    little-endian; a field of shape (2,) is two values), so the loop can fill a record from
    plain numbers with one ``pack_into`` instead of a numpy call per field."""
    codes = {"u8": "Q", "f8": "d", "f4": "f", "u1": "B", "u2": "H"}
    fmt = "<"
    for name in dtype.names or ():
        field = dtype[name]
        fmt += codes[f"{field.base.kind}{field.base.itemsize}"] * int(np.prod(field.shape))
    packer = struct.Struct(fmt)
    if packer.size != dtype.itemsize:
        raise RuntimeError(f"record layout {fmt} is {packer.size} bytes, dtype {dtype.itemsize}")
    return packer


#: One :data:`SAMPLE_DTYPE` record as a struct: ``seq, t, q0, q1, qd0, qd1, x0, x1, xdes0,
#: xdes1, fh0, fh1, fa0, fa1, tau0, tau1, region, sector, k_p, w, flags``.
SAMPLE_STRUCT = _record_struct(SAMPLE_DTYPE)

FLAG_GUARD = 1 << 0
FLAG_TORQUE_LIMIT = 1 << 1
FLAG_FORCE_LIMIT = 1 << 2
FLAG_STOPPED = 1 << 3
FLAG_ESTOP = 1 << 4
FLAG_FAULT = 1 << 5
FLAG_SESSION = 1 << 6
FLAG_CONFIG_RAMP = 1 << 7


@dataclass(frozen=True)
class TelemetryFrame:
    """A run of consecutive samples of one rig (and one session, or none)."""

    rig: str
    session: str
    samples: NDArray[np.void]

    @property
    def first_seq(self) -> int:
        return int(self.samples["seq"][0])

    @property
    def last_seq(self) -> int:
        return int(self.samples["seq"][-1])

    def __len__(self) -> int:
        return int(self.samples.shape[0])


def _pack_id(text: str, what: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 255:
        raise ProtocolError(f"{what} id is longer than 255 bytes")
    return bytes([len(raw)]) + raw


@lru_cache(maxsize=32)
def _column_bytes(n: int) -> NDArray[np.intp]:
    """For ``n`` records, the index of each column byte in the records' bytes, in wire order
    (every column after the other): one gather turns records into columns, one scatter back.
    """
    rows = np.arange(n, dtype=np.intp)[:, None] * SAMPLE_DTYPE.itemsize
    parts = []
    for name in COLUMNS:
        field, offset = SAMPLE_DTYPE.fields[name][:2]  # type: ignore[index]
        parts.append((rows + offset + np.arange(field.itemsize, dtype=np.intp)).ravel())
    index = np.concatenate(parts)
    index.flags.writeable = False
    return index


def encode_frame(frame: TelemetryFrame) -> bytes:
    """The wire bytes of ``frame``; its samples must have consecutive ``seq``."""
    samples = frame.samples
    n = int(samples.shape[0])
    if samples.dtype != SAMPLE_DTYPE or samples.ndim != 1 or not 1 <= n <= MAX_SAMPLES:
        raise ProtocolError(f"a frame holds 1..{MAX_SAMPLES} samples of SAMPLE_DTYPE")
    seq = samples["seq"]
    if n > 1 and not bool((seq[1:] - seq[:-1] == 1).all()):
        raise ProtocolError("frame samples must have consecutive sequence numbers")
    raw = np.ascontiguousarray(samples).view(np.uint8)
    return b"".join(
        (
            _HEADER.pack(MAGIC, FRAME_VERSION, 0, n, int(seq[0])),
            _pack_id(frame.rig, "rig"),
            _pack_id(frame.session, "session"),
            raw[_column_bytes(n)].tobytes(),
        )
    )


def _read_id(buf: memoryview, offset: int, what: str) -> tuple[str, int]:
    if offset >= len(buf):
        raise ProtocolError(f"frame truncated before the {what} id")
    length = buf[offset]
    end = offset + 1 + length
    if end > len(buf):
        raise ProtocolError(f"frame truncated inside the {what} id")
    try:
        return bytes(buf[offset + 1 : end]).decode("utf-8"), end
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"{what} id is not valid utf-8") from exc


def frame_size(n: int) -> int:
    """Bytes of the columns of ``n`` samples."""
    return n * (SAMPLE_DTYPE.itemsize - SAMPLE_DTYPE["seq"].itemsize)


def decode_frame(payload: bytes | bytearray | memoryview) -> TelemetryFrame:
    """Parse wire bytes; :class:`ProtocolError` for anything malformed or of another version."""
    buf = memoryview(bytes(payload))
    if len(buf) < _HEADER.size:
        raise ProtocolError(f"frame of {len(buf)} bytes is shorter than its header")
    magic, version, _flags, n, seq0 = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise ProtocolError("not a telemetry frame (bad magic)")
    if version != FRAME_VERSION:
        raise ProtocolError(f"telemetry frame version {version}; this build reads {FRAME_VERSION}")
    if not 1 <= n <= MAX_SAMPLES:
        raise ProtocolError(f"frame claims {n} samples; allowed 1..{MAX_SAMPLES}")
    rig, offset = _read_id(buf, _HEADER.size, "rig")
    session, offset = _read_id(buf, offset, "session")
    if len(buf) - offset != frame_size(n):
        raise ProtocolError(
            f"frame of {n} samples needs {frame_size(n)} column bytes, has {len(buf) - offset}"
        )
    samples = np.zeros(n, dtype=SAMPLE_DTYPE)
    samples.view(np.uint8)[_column_bytes(n)] = np.frombuffer(buf, dtype=np.uint8, offset=offset)
    samples["seq"] = np.arange(seq0, seq0 + n, dtype=np.uint64)
    return TelemetryFrame(rig=rig, session=session, samples=samples)
