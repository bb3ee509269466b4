"""Per-session bookkeeping of telemetry ingest: what is stored, what is pending, what is
missing. Pure logic (no I/O): :mod:`server.bridge.service` feeds frames in and writes what
:meth:`SessionTrack.take_chunks` returns."""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Interval = tuple[int, int]  # inclusive


def merge(intervals: list[Interval]) -> list[Interval]:
    """Sorted, non-overlapping, non-adjacent union of inclusive intervals."""
    out: list[Interval] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1] + 1:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def subtract(span: Interval, covered: list[Interval]) -> list[Interval]:
    """The parts of ``span`` not in ``covered`` (sorted, merged)."""
    lo, hi = span
    gaps: list[Interval] = []
    cursor = lo
    for a, b in covered:
        if b < cursor:
            continue
        if a > hi:
            break
        if a > cursor:
            gaps.append((cursor, min(a - 1, hi)))
        cursor = max(cursor, b + 1)
        if cursor > hi:
            break
    if cursor <= hi:
        gaps.append((cursor, hi))
    return gaps


def runs(seq: NDArray[np.uint64]) -> list[tuple[int, int]]:
    """Index ranges ``[i, j)`` of consecutive sequence numbers in a sorted array."""
    if seq.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(seq.astype(np.int64)) != 1) + 1
    edges = [0, *breaks.tolist(), int(seq.size)]
    return list(itertools.pairwise(edges))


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
    gaps_filled: int = 0

    @property
    def ended(self) -> bool:
        return self.last_seq is not None

    def add(self, samples: NDArray[np.void], now: float | None = None) -> None:
        if samples.size == 0:
            return
        self.pending.append(samples)
        if self.pending_since is None:
            self.pending_since = time.monotonic() if now is None else now
        top = int(samples["seq"][-1])
        self.max_seen = max(self.max_seen, top)
        low = int(samples["seq"][0])
        if self.first_seq is None or low < self.first_seq:
            self.first_seq = low if self.first_seq is None else self.first_seq

    def pending_count(self) -> int:
        return sum(int(p.size) for p in self.pending)

    def take_chunks(self, max_samples: int) -> list[NDArray[np.void]]:
        """Pending samples not yet stored, deduplicated, sorted, cut into chunks of at most
        ``max_samples`` consecutive samples; clears the pending buffer."""
        if not self.pending:
            return []
        samples = np.concatenate(self.pending)
        self.pending, self.pending_since = [], None
        order = np.argsort(samples["seq"], kind="stable")
        samples = samples[order]
        _, unique = np.unique(samples["seq"], return_index=True)
        samples = samples[unique]
        seq = samples["seq"].astype(np.int64)
        keep = np.ones(seq.size, dtype=bool)
        for a, b in self.stored:
            keep &= ~((seq >= a) & (seq <= b))
        if self.last_seq is not None:
            keep &= seq <= self.last_seq
        if self.first_seq is not None:
            keep &= seq >= self.first_seq
        samples = samples[keep]
        chunks: list[NDArray[np.void]] = []
        for i, j in runs(samples["seq"]):
            for start in range(i, j, max_samples):
                chunks.append(samples[start : min(j, start + max_samples)])
        return chunks

    def mark_stored(self, first: int, last: int) -> None:
        self.stored = merge([*self.stored, (first, last)])

    def missing(self, settle: int = 300) -> list[Interval]:
        """Sequence ranges of this session that are neither stored nor pending. While the
        session runs, the newest ``settle`` samples are not counted (frames in flight)."""
        if self.first_seq is None:
            return []
        hi = self.last_seq if self.last_seq is not None else self.max_seen - settle
        if hi < self.first_seq:
            return []
        covered = list(self.stored)
        for p in self.pending:
            seq = p["seq"]
            covered.extend((int(seq[i]), int(seq[j - 1])) for i, j in runs(seq))
        return subtract((self.first_seq, hi), merge(covered))

    def stored_count(self) -> int:
        return sum(b - a + 1 for a, b in self.stored)

    def complete(self) -> bool:
        return self.ended and self.first_seq is not None and not self.missing() and not self.pending

    def contiguous_upto(self) -> int | None:
        """The highest seq such that every sample from ``first_seq`` to it is stored."""
        if self.first_seq is None or not self.stored or self.stored[0][0] > self.first_seq:
            return None
        return self.stored[0][1]
