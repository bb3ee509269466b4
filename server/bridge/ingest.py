"""Per-session bookkeeping of telemetry ingest: what is stored, what is pending, what is
missing. Pure logic (no I/O): :mod:`server.bridge.service` feeds frames in and writes what
:meth:`SessionTrack.peek_chunks` returns, then :meth:`SessionTrack.commit` once stored."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from controller.protocol import telemetry as tm
from controller.protocol.ranges import Interval, merge, subtract

#: Sample flags of a rig that stopped on its own (safety stop, fault, emergency stop).
STOP_FLAGS = tm.FLAG_STOPPED | tm.FLAG_ESTOP
#: Stored samples kept to compare a late copy with (a few seconds at 1 kHz).
RECENT_SAMPLES = 2000


def runs(seq: NDArray[np.uint64]) -> list[tuple[int, int]]:
    """Index ranges ``[i, j)`` of consecutive sequence numbers in a sorted array."""
    if seq.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(seq.astype(np.int64)) != 1) + 1
    edges = [0, *breaks.tolist(), int(seq.size)]
    return list(itertools.pairwise(edges))


def concat(parts: list[NDArray[np.void]]) -> NDArray[np.void]:
    """The records of ``parts`` (one dtype) one after another. Joined as opaque records:
    numpy's concatenation of structured arrays promotes every field of every part (about
    15 µs a part), which made it the most expensive step of a flush."""
    if len(parts) == 1:
        return parts[0]
    dtype = parts[0].dtype
    raw = np.dtype((np.void, dtype.itemsize))
    joined: NDArray[np.void] = np.concatenate([p.view(raw) for p in parts]).view(dtype)
    return joined


def outside(seq: NDArray[np.int64], ranges: list[Interval]) -> NDArray[np.bool_] | None:
    """Which of ``seq`` lie in none of the inclusive ``ranges``; ``None`` when all of them
    do not (no range meets ``seq``'s span: nothing to mask)."""
    if seq.size == 0:
        return None
    lo, hi = int(seq.min()), int(seq.max())
    keep: NDArray[np.bool_] | None = None
    for a, b in ranges:
        if b < lo or a > hi:
            continue
        out = (seq < a) | (seq > b)
        keep = out if keep is None else keep & out
    return keep


def _differ(copies: NDArray[np.void], stored: NDArray[np.void]) -> int:
    """How many of ``copies`` differ from the sample of the same ``seq`` in ``stored``
    (those ``stored`` does not hold are not compared)."""
    order = np.argsort(stored["seq"], kind="stable")
    seq = stored["seq"][order]
    at = np.searchsorted(seq, copies["seq"])
    found = at < seq.size
    found[found] = seq[at[found]] == copies["seq"][found]
    if not found.any():
        return 0
    raw = np.dtype((np.void, stored.dtype.itemsize))
    first = stored[order[at[found]]].view(raw)
    return int(np.count_nonzero(first != copies[found].view(raw)))


@dataclass
class SessionTrack:
    """One session being recorded."""

    session_id: str
    rig_id: str
    first_seq: int | None = None
    last_seq: int | None = None
    stored: list[Interval] = field(default_factory=list)
    pending: list[NDArray[np.void]] = field(default_factory=list)
    pending_since: float | None = None
    max_seen: int = -1
    requested: dict[Interval, float] = field(default_factory=dict)
    replay_attempts: int = 0
    inflight: int = 0  # replay queries running for this session
    tail_asked: float = 0.0  # monotonic time the samples up to a stop were last asked for
    resolved_since: float | None = None  # monotonic time the end became known
    reason_pending: bool = False  # stopped by the rig; its reason not received yet
    gaps_filled: int = 0
    stop_seq: int | None = None
    dropped_from_memory: int = 0
    end_state: str = ""
    end_reason: str = ""
    #: Ranges the rig answered, completely, that it no longer holds (its journal and ring
    #: are gone there): not asked for again, counted as missing at the end.
    gone: list[Interval] = field(default_factory=list)
    piece: int = 20_000  # samples per replay query (halved on a timeout, doubled on success)
    backoff: float = 0.0  # s before the next replay after a failed one (busy, timeout, away)
    retry_at: float = 0.0  # monotonic time the next replay may be asked
    replay_failures: int = 0  # replays in a row that did not get a complete answer
    #: Samples received twice, the second copy different from the first (the first is kept).
    conflicts: int = 0
    #: The newest chunks stored (about :data:`RECENT_SAMPLES` samples, oldest first).
    recent: list[NDArray[np.void]] = field(default_factory=list)

    @property
    def ended(self) -> bool:
        """The end is known (``last_seq``) or being fetched (``-1``: the tail is replayed)."""
        return self.last_seq is not None

    def add(self, samples: NDArray[np.void], now: float | None = None) -> int | None:
        """Take received samples; the ``seq`` of the first sample flagged stopped or
        emergency-stopped (the rig's own stop: the session ends there), if any."""
        if samples.size == 0:
            return None
        self.pending.append(samples)
        if self.pending_since is None:
            self.pending_since = time.monotonic() if now is None else now
        top = int(samples["seq"][-1])
        self.max_seen = max(self.max_seen, top)
        low = int(samples["seq"][0])
        if self.first_seq is None or low < self.first_seq:
            self.first_seq = low if self.first_seq is None else self.first_seq
        stopped = (samples["flags"] & STOP_FLAGS) != 0
        if not stopped.any():
            return None
        if self.first_seq is not None:
            stopped &= samples["seq"] >= self.first_seq
        if not stopped.any():
            return None
        seq = int(samples["seq"][np.flatnonzero(stopped)[0]])
        if self.stop_seq is None or seq < self.stop_seq:
            self.stop_seq = seq
            self.end_at(seq)
        return seq

    def end_at(self, seq: int) -> None:
        """The session ends at ``seq`` unless an earlier end is known."""
        if self.last_seq is None or self.last_seq < 0 or seq < self.last_seq:
            self.last_seq = seq

    def pending_count(self) -> int:
        return sum(int(p.size) for p in self.pending)

    def peek_chunks(
        self, max_samples: int, max_pending: int | None = None
    ) -> list[NDArray[np.void]]:
        """Pending samples not yet stored, deduplicated, sorted, within the session's span,
        cut into chunks of at most ``max_samples`` consecutive samples. The pending buffer
        keeps them (consolidated) until :meth:`commit` says they are stored. Beyond
        ``max_pending`` samples the oldest are dropped from memory (they are still on the rig
        and come back by replay as a gap); returns the chunks."""
        if not self.pending:
            return []
        samples = concat(self.pending)
        seq = samples["seq"]
        if seq.size > 1 and not bool(np.all(seq[1:] > seq[:-1])):  # out of order, repeats
            samples = samples[np.argsort(seq, kind="stable")]
            ordered = samples["seq"]
            twice = np.flatnonzero(ordered[1:] == ordered[:-1])
            if twice.size:  # a copy that differs from the first one received is a violation
                raw = samples.view(np.dtype((np.void, samples.dtype.itemsize)))
                self.conflicts += int(np.count_nonzero(raw[twice] != raw[twice + 1]))
            _, unique = np.unique(ordered, return_index=True)  # the first received
            samples = samples[unique]
        seq = samples["seq"].astype(np.int64)
        ranges = list(self.stored)
        if self.last_seq is not None and self.last_seq >= 0:
            ranges.append((self.last_seq + 1, 1 << 62))
        if self.first_seq is not None:
            ranges.append((-(1 << 62), self.first_seq - 1))
        keep = outside(seq, ranges)
        if keep is not None:
            if self.recent and not keep.all():
                self.conflicts += _differ(samples[~keep], concat(self.recent))
            samples = samples[keep]
        if max_pending is not None and samples.size > max_pending:
            self.dropped_from_memory += int(samples.size - max_pending)
            samples = samples[-max_pending:]
        self.pending = [samples] if samples.size else []
        if not self.pending:
            self.pending_since = None
        chunks: list[NDArray[np.void]] = []
        for i, j in runs(samples["seq"]):
            for start in range(i, j, max_samples):
                chunks.append(samples[start : min(j, start + max_samples)])
        return chunks

    def commit(self, chunks: list[NDArray[np.void]]) -> None:
        """The chunks (all or the first few of the last :meth:`peek_chunks`) are stored;
        the rest stays pending."""
        done = [(int(c["seq"][0]), int(c["seq"][-1])) for c in chunks if c.size]
        for a, b in done:
            self.mark_stored(a, b)
        self.recent.extend(c for c in chunks if c.size)  # to compare a later copy with
        while sum(int(c.size) for c in self.recent[1:]) >= RECENT_SAMPLES:
            self.recent.pop(0)
        rest: list[NDArray[np.void]] = []
        for p in self.pending:
            keep = outside(p["seq"].astype(np.int64), done)
            if keep is None:
                rest.append(p)
            elif keep.any():
                rest.append(p[keep])
        self.pending = rest
        if not rest:
            self.pending_since = None

    def mark_stored(self, first: int, last: int) -> None:
        self.stored = merge([*self.stored, (first, last)])

    def missing(self, settle: int = 300) -> list[Interval]:
        """Sequence ranges of this session that are neither stored nor pending. While the
        session runs, the newest ``settle`` samples are not counted (frames in flight)."""
        if self.first_seq is None:
            return []
        hi = (
            self.last_seq
            if self.last_seq is not None and self.last_seq >= 0
            else self.max_seen - settle
        )
        if hi < self.first_seq:
            return []
        covered = list(self.stored)
        if self.pending:  # runs of consecutive seq, in whatever order the frames came
            seq = np.concatenate([p["seq"] for p in self.pending])
            covered.extend((int(seq[i]), int(seq[j - 1])) for i, j in runs(seq))
        return subtract((self.first_seq, hi), merge(covered))

    def wanted(self, settle: int = 300) -> list[Interval]:
        """The missing ranges the rig may still hold (:meth:`missing` less :attr:`gone`)."""
        out: list[Interval] = []
        gone = merge(self.gone)
        for gap in self.missing(settle):
            out.extend(subtract(gap, gone))
        return out

    def mark_gone(self, ranges: list[Interval]) -> None:
        """The rig answered that it holds nothing of ``ranges`` (only up to :attr:`max_seen`:
        what it has not sent yet is not gone)."""
        clipped = [(a, min(b, self.max_seen)) for a, b in ranges if a <= self.max_seen]
        if clipped:
            self.gone = merge([*self.gone, *clipped])

    def stored_count(self) -> int:
        return sum(b - a + 1 for a, b in self.stored)

    def complete(self) -> bool:
        return self.ended and self.first_seq is not None and not self.missing() and not self.pending

    def contiguous_upto(self) -> int | None:
        """The highest seq such that every sample from ``first_seq`` to it is stored."""
        if self.first_seq is None or not self.stored or self.stored[0][0] > self.first_seq:
            return None
        return self.stored[0][1]
