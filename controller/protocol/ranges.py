"""Ranges of sample sequence numbers, inclusive at both ends, as the replay protocol names
them (``ReplayRequest``, ``StoredAck``): their union and what of a span they leave out. The
one interval arithmetic of the rig (what its journal and ring still hold) and the server
(what it stored and what it must ask again)."""

from __future__ import annotations

#: ``(first, last)`` sequence numbers, both included.
Interval = tuple[int, int]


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
    """The parts of ``span`` not in ``covered`` (``covered`` sorted by start; it may
    overlap), in order."""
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
