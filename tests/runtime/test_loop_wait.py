"""How the loop waits and shares the interpreter (issue 12), by behaviour, never by the clock:
the spin it chooses idle and streaming, the switch intervals around its tick, the sender
woken once per frame, the statistics it keeps."""

from __future__ import annotations

import sys
import threading
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.protocol import Command
from controller.protocol import telemetry as tm
from controller.runtime.loop import FixedRateLoop, LoopStats
from tests.runtime.test_bumpless import make_core, start


def _wait_for(predicate: Any, what: str) -> None:
    """Poll ``predicate`` (a bound on waiting only: a stalled loop fails, a slow one passes)."""
    done = threading.Event()
    for _ in range(3000):
        if predicate():
            return
        done.wait(0.01)
    raise AssertionError(f"never happened: {what}")


def _running(core: Any) -> bool:
    return bool(core.running)


def test_the_idle_loop_spins_least_and_a_session_gets_the_adaptive_spin() -> None:
    core, _ = make_core()
    loop = FixedRateLoop(core, 1000.0, spin_us=250.0, min_spin_us=20.0, manage_gc=False)
    assert not _running(core)
    assert loop.spin() == loop.idle_spin_ns == 20_000
    start(core)
    core.tick()
    assert _running(core)
    assert loop.spin() == loop.spin_ns == 250_000  # cautious until it has measured
    for _ in range(256):
        loop._adapt(40_000)
    assert loop.spin() == 60_000  # 1.5 × p99 of the overshoots
    fixed = FixedRateLoop(core, 1000.0, spin_us=100.0, adaptive=False, manage_gc=False)
    core.submit_command(Command(command_id="end", kind="stop", session_id="s-1"))
    core.tick()
    assert not _running(core)
    assert loop.spin() == 20_000
    assert fixed.spin() == 100_000  # a fixed spin is the spin, idle or not


@settings(max_examples=60, deadline=None)
@given(rate=st.floats(100.0, 4000.0), spin=st.floats(0.0, 5000.0), low=st.floats(0.0, 500.0))
def test_the_spin_is_at_most_half_a_period_so_the_loop_sleeps_every_tick(
    rate: float, spin: float, low: float
) -> None:
    core, _ = make_core()
    loop = FixedRateLoop(core, rate, spin_us=spin, min_spin_us=low, manage_gc=False)
    assert 0 <= loop.min_spin_ns <= loop.max_spin_ns <= loop.period_ns // 2
    for late in (0, 10**9):
        for _ in range(256):
            loop._adapt(late)
        assert loop.min_spin_ns <= loop.spin_ns <= loop.max_spin_ns


def test_the_tick_runs_under_the_hold_interval_and_the_sleep_under_the_fast_one() -> None:
    """From its wake to the end of its tick the loop asks for the long switch interval (the
    other threads wait for its sleep); it puts the short one back before sleeping and when
    it stops."""
    core, _ = make_core()
    seen: list[float] = []
    original = core.tick

    def tick() -> None:
        seen.append(sys.getswitchinterval())
        original()

    core.tick = tick  # type: ignore[method-assign]
    loop = FixedRateLoop(core, 1000.0, manage_gc=False, switch_fast_s=2e-4, switch_hold_s=4e-3)
    loop.watchdog.timeout_s = 5.0
    before = sys.getswitchinterval()
    try:
        loop.start()
        _wait_for(lambda: len(seen) >= 50, "50 ticks")
    finally:
        loop.stop()
        loop.join(timeout=10.0)
    try:
        assert not loop.is_alive()
        assert {round(s * 1e6) for s in seen} == {4000}  # the interpreter keeps whole µs
        assert round(sys.getswitchinterval() * 1e6) == 200
    finally:
        sys.setswitchinterval(before)


def test_the_sender_is_woken_once_per_frame_not_per_sample() -> None:
    """The loop wakes the sender when a frame is handed off (50 samples) or a message is
    queued, never per tick."""
    core, _ = make_core()
    start(core)
    core.tick()  # the start's acknowledgement is queued: one wake
    core.handoff.clear()

    class Counting(threading.Event):
        sets = 0

        def set(self) -> None:
            Counting.sets += 1
            super().set()

    wake = Counting()
    core.wake = core.outbox.wake = wake
    frames_before, queued_before = len(core.ring), core.outbox.qsize()
    for _ in range(500):
        core.tick()
    frames = len(core.ring) - frames_before
    assert frames == 500 // core.builder.size
    assert len(core.handoff) == frames
    assert Counting.sets == frames + core.outbox.qsize() - queued_before


_NS = st.integers(0, 5_000_000)


@settings(max_examples=100, deadline=None)
@given(
    records=st.lists(st.tuples(_NS, _NS), min_size=0, max_size=400),
    window=st.integers(8, 128),
    last=st.one_of(st.none(), st.integers(1, 200)),
)
def test_loop_statistics_are_the_nearest_rank_figures_of_the_newest_ticks(
    records: list[tuple[int, int]], window: int, last: int | None
) -> None:
    stats = LoopStats(1_000_000, window=window)
    for period_ns, work_ns in records:
        stats.record(period_ns, work_ns)
    assert stats.ticks == len(records)
    full = stats.summary(last)
    short = stats.summary(last, work=False)
    assert set(full) == {
        "period_mean_us",
        "jitter_p50_us",
        "jitter_p99_us",
        "jitter_max_us",
        "work_p50_us",
        "work_p99_us",
        "work_max_us",
    }
    assert set(short) == {k for k in full if not k.startswith("work")}
    n = min(len(records), window, last if last is not None else window)
    if n < 2:
        assert all(v == 0.0 for v in full.values())
        return
    newest = records[len(records) - n :]
    periods = np.array([p for p, _ in newest[1:]], dtype=np.int64)
    work = np.array([w for _, w in newest], dtype=np.int64)
    jitter = np.abs(periods - 1_000_000)
    for name, values in (("jitter", jitter), ("work", work)):
        for q, key in ((50, "p50"), (99, "p99"), (100, "max")):
            want = float(np.percentile(values, q, method="nearest")) / 1000.0
            assert full[f"{name}_{key}_us"] == want
        assert full[f"{name}_p50_us"] <= full[f"{name}_p99_us"] <= full[f"{name}_max_us"]
    assert full["period_mean_us"] == float(periods.mean()) / 1000.0
    assert {k: full[k] for k in short} == short


def test_a_frame_encodes_to_the_same_columns_as_field_by_field() -> None:
    """The one-gather encoding is the documented layout: each column after the other."""
    rng = np.random.default_rng(3)
    for n in (1, 2, 50, 1000):
        samples = np.zeros(n, dtype=tm.SAMPLE_DTYPE)
        samples["seq"] = np.arange(7, 7 + n)
        for name in tm.COLUMNS:
            field = tm.SAMPLE_DTYPE[name]
            raw = rng.integers(0, 256, size=(n, field.itemsize), dtype=np.uint8)
            samples[name] = raw.view(field.base).reshape((n, *field.shape))
        frame = tm.TelemetryFrame("rig-1", "s-1", samples)
        payload = tm.encode_frame(frame)
        columns = b"".join(np.ascontiguousarray(samples[c]).tobytes() for c in tm.COLUMNS)
        assert payload.endswith(columns)
        back = tm.decode_frame(payload)
        assert back.samples.tobytes() == samples.tobytes()
