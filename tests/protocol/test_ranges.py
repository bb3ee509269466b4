"""The one interval arithmetic (controller.protocol.ranges), used by the rig's replay and the
server's gap tracking: worked cases and properties over random ranges."""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st

from controller.protocol.ranges import merge, subtract

spans = st.tuples(st.integers(0, 200), st.integers(0, 60)).map(lambda p: (p[0], p[0] + p[1]))


def test_worked_cases() -> None:
    assert merge([(5, 7), (0, 2), (3, 4), (10, 12), (11, 20)]) == [(0, 7), (10, 20)]
    assert subtract((0, 20), [(2, 4), (3, 6), (10, 10)]) == [(0, 1), (7, 9), (11, 20)]
    assert subtract((5, 5), [(0, 9)]) == [] and subtract((5, 6), []) == [(5, 6)]


@given(spans, st.lists(spans, max_size=12))
def test_what_is_left_out_and_what_is_covered_make_the_span_exactly(
    span: tuple[int, int], covered: list[tuple[int, int]]
) -> None:
    inside = {i for a, b in covered for i in range(a, b + 1)}
    gaps = subtract(span, sorted(covered))  # sorted by start, overlaps allowed (the rig's)
    left = [i for a, b in gaps for i in range(a, b + 1)]
    assert left == sorted(set(left))  # in order, disjoint
    assert set(left) == set(range(span[0], span[1] + 1)) - inside
    assert subtract(span, merge(covered)) == gaps
    union = merge(covered)
    assert {i for a, b in union for i in range(a, b + 1)} == inside
    assert all(b + 1 < c for (_, b), (c, _) in itertools.pairwise(union))
