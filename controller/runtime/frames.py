"""Telemetry frames on the controller side: assembly in the loop, the in-memory ring and the
on-disk session journal that the replay queryable serves from."""

from __future__ import annotations

import struct
import threading
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from controller.protocol.errors import ProtocolError
from controller.protocol.telemetry import (
    SAMPLE_DTYPE,
    SAMPLE_STRUCT,
    TelemetryFrame,
    decode_frame,
    encode_frame,
)

_LEN = struct.Struct("<I")


class FrameBuilder:
    """Collects samples into frames of ``size``; one preallocated array, reused."""

    def __init__(self, rig: str, size: int = 50) -> None:
        self.rig = rig
        self.size = size
        self._buf = np.zeros(size, dtype=SAMPLE_DTYPE)
        self._raw = self._buf.view(np.uint8).data  # the same bytes, for :meth:`put`
        self._n = 0
        self._session = ""

    def slot(self) -> NDArray[np.void]:
        """The record to fill for the next sample (valid until :meth:`commit`)."""
        return self._buf[self._n : self._n + 1]

    def put(self, values: tuple[float | int, ...]) -> bool:
        """Fill the next slot from plain numbers in :data:`SAMPLE_STRUCT` order with one
        ``pack_into`` (the loop's scalar path). ``False`` when a value does not fit its column
        (a finite float beyond float32, an integer out of range): fill :meth:`slot` instead,
        which overwrites whatever was packed."""
        try:
            SAMPLE_STRUCT.pack_into(self._raw, self._n * SAMPLE_STRUCT.size, *values)
        except (struct.error, OverflowError):
            return False
        return True

    def commit(self, session: str) -> TelemetryFrame | None:
        """Count the filled slot; return a finished frame when full. A change of session
        flushes first, so no frame mixes two sessions (call :meth:`flush` before that)."""
        self._session = session
        self._n += 1
        if self._n == self.size:
            return self.flush()
        return None

    def latest(self) -> NDArray[np.void] | None:
        """A copy of the newest committed sample, shape (1,) (for the live-state message, read
        from the sender thread: the loop writes the next slot, never this one), or ``None``."""
        n = self._n
        if n == 0 and self._buf["seq"][-1] == 0 and self._buf["t"][-1] == 0.0:
            return None  # nothing committed yet
        i = n - 1 if n else self.size - 1
        return self._buf[i : i + 1].copy()

    def flush(self) -> TelemetryFrame | None:
        """The partial frame, if any."""
        if self._n == 0:
            return None
        # one bytes copy (0.6 µs for 50 samples; a structured array's .copy() took 6 µs)
        raw = bytearray(self._raw[: self._n * SAMPLE_DTYPE.itemsize])
        frame = TelemetryFrame(self.rig, self._session, np.frombuffer(raw, dtype=SAMPLE_DTYPE))
        self._n = 0
        return frame


class FrameRing:
    """The last ``capacity`` frames, thread-safe, looked up by sequence range."""

    def __init__(self, capacity: int = 6000) -> None:
        self._frames: deque[TelemetryFrame] = deque(maxlen=capacity)
        self._lock = threading.Lock()

    def append(self, frame: TelemetryFrame) -> None:
        with self._lock:
            self._frames.append(frame)

    def __len__(self) -> int:
        return len(self._frames)

    def span(self) -> tuple[int, int] | None:
        with self._lock:
            if not self._frames:
                return None
            return self._frames[0].first_seq, self._frames[-1].last_seq

    def collect(self, first: int, last: int) -> list[TelemetryFrame]:
        """Frames overlapping ``[first, last]``, trimmed to it, in order."""
        with self._lock:
            frames = list(self._frames)
        return [f for f in (trim(frame, first, last) for frame in frames) if f is not None]


def trim(frame: TelemetryFrame, first: int, last: int) -> TelemetryFrame | None:
    """The part of ``frame`` with ``first ≤ seq ≤ last``, or ``None``."""
    if frame.last_seq < first or frame.first_seq > last:
        return None
    seq = frame.samples["seq"]
    keep = (seq >= first) & (seq <= last)
    if keep.all():
        return frame
    return TelemetryFrame(frame.rig, frame.session, frame.samples[keep])


class SessionJournal:
    """Append-only file of one session's frames (``u32`` length + frame bytes each), with an
    in-memory index; survives controller restarts (the index is rebuilt on open)."""

    def __init__(self, directory: Path, rig: str, session: str) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / f"{rig}.{session}.rtj"
        self.session = session
        self._index: list[tuple[int, int, int, int]] = []  # first, last, offset, length
        self._lock = threading.Lock()
        if self.path.exists():
            self._rebuild()
        self._file = self.path.open("ab")

    def _rebuild(self) -> None:
        data = self.path.read_bytes()
        offset = 0
        while offset + _LEN.size <= len(data):
            (length,) = _LEN.unpack_from(data, offset)
            start = offset + _LEN.size
            if start + length > len(data):
                break  # a torn last write: ignore it
            try:
                frame = decode_frame(data[start : start + length])
            except ProtocolError:
                break  # a corrupt record: keep what precedes it
            self._index.append((frame.first_seq, frame.last_seq, start, length))
            offset = start + length
        with self.path.open("r+b") as f:
            f.truncate(offset)

    def append(self, frame: TelemetryFrame, payload: bytes | None = None) -> bool:
        """Write ``frame``; ``False`` (nothing written) once the journal is closed: the
        server stored the whole session, so a frame of it still on its way is not needed."""
        raw = payload if payload is not None else encode_frame(frame)
        with self._lock:
            if self._file.closed:
                return False
            offset = self._file.tell() + _LEN.size
            self._file.write(_LEN.pack(len(raw)) + raw)
            self._file.flush()
            self._index.append((frame.first_seq, frame.last_seq, offset, len(raw)))
            return True

    @property
    def last_seq(self) -> int | None:
        with self._lock:
            return self._index[-1][1] if self._index else None

    @property
    def first_seq(self) -> int | None:
        with self._lock:
            return self._index[0][0] if self._index else None

    def spans(self, first: int, last: int) -> list[tuple[int, int]]:
        """``(first_seq, last_seq)`` of the journalled frames overlapping ``[first, last]``."""
        with self._lock:
            return [(a, b) for a, b, _, _ in self._index if b >= first and a <= last]

    def iter_frames(self, first: int, last: int) -> Iterator[TelemetryFrame]:
        """The journalled frames overlapping ``[first, last]``, trimmed, read one at a time
        (memory stays one frame whatever the range)."""
        with self._lock:
            wanted = [(o, n) for a, b, o, n in self._index if b >= first and a <= last]
        if not wanted:
            return
        with self.path.open("rb") as f:
            for offset, length in wanted:
                f.seek(offset)
                frame = trim(decode_frame(f.read(length)), first, last)
                if frame is not None:
                    yield frame

    def collect(self, first: int, last: int) -> list[TelemetryFrame]:
        return list(self.iter_frames(first, last))

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def delete(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)


def reload_journals(directory: Path, rig: str) -> dict[str, SessionJournal]:
    """The journals a previous process of ``rig`` left in ``directory`` (by session id), their
    indexes rebuilt (a torn last write is cut off); empty ones are deleted."""
    found: dict[str, SessionJournal] = {}
    if not directory.is_dir():
        return found
    prefix = f"{rig}."
    for path in sorted(directory.glob(f"{rig}.*.rtj")):
        session = path.name[len(prefix) : -len(".rtj")]
        if not session or "." in session:
            continue
        try:
            journal = SessionJournal(directory, rig, session)
        except OSError:
            continue  # unreadable: left on disk for an engineer, not served
        if journal.last_seq is None:
            journal.delete()
            continue
        found[session] = journal
    return found
