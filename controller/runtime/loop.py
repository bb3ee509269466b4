"""The fixed-rate loop: wakes every period, runs one tick, keeps timing statistics.

It sleeps until shortly before the deadline and spins the rest, so the period does not
depend on the scheduler's sleep granularity. It never waits on anything but the clock. The
spin is adaptive: the loop measures how late ``time.sleep`` returns (the machine's wake-up
latency) and spins only for ``spin_margin`` × the 99th percentile of the last 256 of those,
within ``[min_spin_us, spin_us]`` and never more than half a period. With no session
running it spins only ``idle_spin_us`` (default ``min_spin_us``): the idle loop keeps its
rate but its period takes the sleep's jitter, so an idle controller sleeps, not spins.
On Linux it asks for 1 µs timer slack (``PR_SET_TIMERSLACK``; the default 50 µs is pure
added latency), ``SCHED_FIFO`` when privileged and, if given, a CPU of its own; it runs on
without each when refused (:attr:`FixedRateLoop.realtime` tells what it got).

The other threads of the process (sender, Zenoh callbacks, replay, watchdog) share the
interpreter lock. While the loop sleeps the switch interval is ``switch_fast_s`` (0.1 ms): a
thread holding the lock when the loop wakes gives it up within that. From waking to the
end of the tick it is ``switch_hold_s`` (5 ms): a thread that asks for the lock then waits
for the loop's next sleep instead of forcing it out of its spin or its tick.

Python's cyclic garbage collector can stop every thread for milliseconds. The loop turns
automatic collection off for the process (``manage_gc``) and runs the cheap young-generation
collection itself, in the slack after a tick, once every ``gc_every`` ticks; the data the
runtime allocates per tick (numpy arrays, small tuples) is freed by reference counting.

The loop cannot die: :meth:`ControlCore.tick` latches whatever a tick raises, and the loop
catches anything that still escapes (counted in ``errors``), puts the rig in torque off and
keeps its period. A :class:`Watchdog` thread, started with the loop, removes motor power
(``rig.disable()``) when ticks stop for ``RuntimeLimits.watchdog_s``.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import math
import os
import sys
import threading
import time

import numpy as np
from numpy.typing import NDArray

from controller.runtime.core import ControlCore


class LoopStats:
    """Periods and work times of the last ``window`` ticks (ns), overruns and missed periods."""

    def __init__(self, period_ns: int, window: int = 10000) -> None:
        self.period_ns = period_ns
        self._periods = np.zeros(window, dtype=np.int64)
        self._work = np.zeros(window, dtype=np.int64)
        self._n = 0
        self.overruns = 0  # ticks whose work took longer than a period
        self.missed = 0  # deadlines skipped because the loop woke or finished late
        self.ticks = 0

    def record(self, period_ns: int, work_ns: int) -> None:
        i = self._n % self._periods.size
        self._periods[i] = period_ns
        self._work[i] = work_ns
        self._n += 1
        self.ticks += 1

    def summary(self, last: int | None = None, *, work: bool = True) -> dict[str, float]:
        """Mean period and jitter percentiles (|period − nominal|), µs, over the whole window
        or its ``last`` ticks; ``work = False`` leaves out the work percentiles.

        One sort per array (numpy sorts with the interpreter lock released): the status the
        sender publishes 5 times a second asks for the last 2000 ticks only, so that no
        other thread holds the lock for long while the loop wants it back."""
        n = min(self._n, self._periods.size)
        if last is not None:
            n = min(n, last)
        keys = ["period_mean_us", "jitter_p50_us", "jitter_p99_us", "jitter_max_us"]
        if work:
            keys += ["work_p50_us", "work_p99_us", "work_max_us"]
        if n < 2:
            return dict.fromkeys(keys, 0.0)
        size = self._periods.size
        end = self._n % size
        idx = np.arange(end - n, end) % size  # the newest n, oldest first
        periods = self._periods[idx[1:]]
        out = {"period_mean_us": float(periods.mean()) / 1000.0}
        out.update(_spread("jitter", np.sort(np.abs(periods - self.period_ns))))
        if work:
            out.update(_spread("work", np.sort(self._work[idx])))
        return out


def _spread(name: str, ordered: NDArray[np.int64]) -> dict[str, float]:
    """p50, p99 and max (µs) of sorted nanoseconds (nearest rank)."""
    last = ordered.size - 1
    return {
        f"{name}_p50_us": float(ordered[round(0.50 * last)]) / 1000.0,
        f"{name}_p99_us": float(ordered[round(0.99 * last)]) / 1000.0,
        f"{name}_max_us": float(ordered[last]) / 1000.0,
    }


_PR_SET_TIMERSLACK = 29  # linux/prctl.h


def _set_timer_slack(ns: int) -> bool:
    """This thread's timer slack (Linux ``prctl``); False where unavailable."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)  # the process's own libc (no lookup)
        return int(libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def realtime_setup(priority: int = 10, cpu: int | None = None) -> dict[str, object]:
    """Best-effort real-time settings for the calling thread: 1 µs timer slack,
    ``SCHED_FIFO`` at ``priority`` (needs ``CAP_SYS_NICE`` or an rtprio limit) and, when
    ``cpu`` is given, affinity to that CPU (for one isolated with ``isolcpus``). Each one
    that is refused is skipped; the return value says what was obtained."""
    got: dict[str, object] = {"timer_slack_1us": _set_timer_slack(1000)}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got["sched_fifo"] = True
    except (AttributeError, OSError):
        got["sched_fifo"] = False
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            got["cpu"] = cpu
        except (AttributeError, OSError, ValueError):
            got["cpu"] = None
    return got


class FixedRateLoop(threading.Thread):
    """Calls ``core.tick()`` at ``rate_hz`` until :meth:`stop`.

    ``spin_us`` is the longest spin before a deadline (µs, at most half the period) and
    ``min_spin_us`` the shortest; ``idle_spin_us`` the spin with no session running;
    ``adaptive = False`` always spins ``spin_us``. ``cpu`` pins the loop thread.
    ``switch_fast_s`` / ``switch_hold_s`` are the interpreter's switch intervals (s) while
    the loop sleeps / from its wake to the end of its tick (``switch_hold_s = 0`` keeps
    ``switch_fast_s`` throughout).
    """

    def __init__(
        self,
        core: ControlCore,
        rate_hz: float = 1000.0,
        spin_us: float = 250.0,
        *,
        manage_gc: bool = True,
        gc_every: int = 500,
        adaptive: bool = True,
        min_spin_us: float = 20.0,
        spin_margin: float = 1.5,
        cpu: int | None = None,
        realtime: bool = True,
        idle_spin_us: float | None = None,
        switch_fast_s: float = 1e-4,
        switch_hold_s: float = 5e-3,
    ) -> None:
        super().__init__(name=f"loop-{core.rig_id}", daemon=True)
        if not (100.0 <= rate_hz <= 4000.0):
            raise ValueError(f"rate {rate_hz!r} Hz must lie in [100, 4000]")
        self.core = core
        self.period_ns = round(1e9 / rate_hz)
        # at most half the period: the loop sleeps (and lets the other threads run) every tick
        self.max_spin_ns = min(round(spin_us * 1000), self.period_ns // 2)
        self.min_spin_ns = min(self.max_spin_ns, round(min_spin_us * 1000))
        self.spin_ns = self.max_spin_ns  # current spin; adapted when ``adaptive``
        #: spin with no session running: the idle loop's jitter matters less than its CPU
        self.idle_spin_ns = self.min_spin_ns if idle_spin_us is None else round(idle_spin_us * 1000)
        self.switch_fast_s, self.switch_hold_s = switch_fast_s, switch_hold_s
        self.adaptive = adaptive
        self.spin_margin = spin_margin
        self._late = np.zeros(256, dtype=np.int64)  # how late sleep() returned, ns
        self._late_n = 0
        self.cpu = cpu
        self.use_realtime = realtime
        self.realtime: dict[str, object] = {}
        self.thread_cpu_s = 0.0  # CPU time of the loop thread, updated every 100 ticks
        self.stats = LoopStats(self.period_ns)
        self._halt = threading.Event()
        self._streak = 0
        self.manage_gc = manage_gc
        self.gc_every = gc_every
        self.error: BaseException | None = None
        self.errors = 0  # exceptions that escaped the core's own handling
        self.watchdog = Watchdog(core, core.limits.watchdog_s)

    def start(self) -> None:
        super().start()
        self.watchdog.start()

    def stop(self) -> None:
        self._halt.set()
        self.watchdog.stop()

    def _tick(self) -> None:
        try:
            self.core.tick()
        except Exception as exc:  # the core handles its own; this is the last resort
            self.errors += 1
            self.error = exc
            with contextlib.suppress(Exception):
                self.core.watchdog_expired(f"loop error ({type(exc).__name__})")

    def spin(self) -> int:
        """How long (ns) the loop spins before the next deadline: the adaptive spin while a
        session runs, ``idle_spin_ns`` otherwise (with ``adaptive``): an idle loop still ticks
        at the full rate (the watchdog, the damping stops) but takes the sleep's own jitter
        rather than a core's worth of spinning."""
        if self.adaptive and not self.core.running:
            return self.idle_spin_ns
        return self.spin_ns

    def _adapt(self, late_ns: int) -> None:
        """Learn the wake-up latency: every 256 sleeps, spin = margin × their p99."""
        self._late[self._late_n] = late_ns
        self._late_n += 1
        if self._late_n == self._late.size:
            self._late_n = 0
            p99 = float(np.percentile(self._late, 99))
            spin = round(self.spin_margin * p99)
            self.spin_ns = min(self.max_spin_ns, max(self.min_spin_ns, spin))

    def run(self) -> None:
        fast, hold = self.switch_fast_s, self.switch_hold_s
        sys.setswitchinterval(fast)
        if self.use_realtime:
            # Real-time priority and a CPU when permitted; otherwise the normal scheduler.
            self.realtime = realtime_setup(cpu=self.cpu)
        if self.manage_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        clock = time.perf_counter_ns
        period = self.period_ns
        deadline = clock() + period
        last_start = deadline - period
        try:
            while not self._halt.is_set():
                remaining = deadline - clock()
                spin = self.spin()
                if remaining > spin:
                    wake = deadline - spin
                    if hold:
                        sys.setswitchinterval(fast)
                    time.sleep(max(0, wake - clock()) / 1e9)
                    if hold:
                        sys.setswitchinterval(hold)
                    if self.adaptive:
                        self._adapt(max(0, clock() - wake))
                while clock() < deadline:
                    pass
                start = clock()
                self._tick()
                end = clock()
                self.stats.record(start - last_start, end - start)
                if end - start > period:
                    self.stats.overruns += 1
                    self._streak += 1
                    if self._streak == self.core.limits.overrun_streak:
                        self.core.fault(f"overrun streak of {self._streak} periods")
                else:
                    self._streak = 0
                last_start = start
                deadline += period
                if self.stats.ticks % 100 == 0:
                    self.thread_cpu_s = time.thread_time()
                if end >= deadline:  # woke late or ran long: skip, never burst to catch up
                    missed = (end - deadline) // period + 1
                    self.stats.missed += int(missed)
                    deadline += missed * period
                    if hold:  # no sleep before the next tick: let the others run once
                        sys.setswitchinterval(fast)
                        time.sleep(0)
                        sys.setswitchinterval(hold)
                elif (
                    self.manage_gc
                    and self.stats.ticks % self.gc_every == 0
                    and deadline - clock() > period // 2
                ):
                    gc.collect(0)
        except BaseException as exc:  # the loop must not die silently
            self.error = exc
            raise
        finally:
            sys.setswitchinterval(fast)


class Watchdog(threading.Thread):
    """Removes motor power when the loop stops ticking: checks ``core.ticks`` every
    ``timeout_s / 5`` and, when it has not moved for ``timeout_s`` seconds while the loop
    should be running, calls :meth:`ControlCore.watchdog_expired` once (which calls
    ``rig.disable()`` from this thread). It re-arms when ticks resume (the latched fault
    then needs a reset)."""

    def __init__(self, core: ControlCore, timeout_s: float) -> None:
        super().__init__(name=f"watchdog-{core.rig_id}", daemon=True)
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"watchdog timeout {timeout_s!r} s must be finite and > 0")
        self.core = core
        self.timeout_s = timeout_s
        self.trips = 0
        self._halt = threading.Event()

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        last, since, tripped = self.core.ticks, time.monotonic(), False
        while not self._halt.wait(self.timeout_s / 5.0):
            ticks, now = self.core.ticks, time.monotonic()
            if ticks != last:
                last, since, tripped = ticks, now, False
            elif not tripped and now - since >= self.timeout_s:
                tripped = True
                self.trips += 1
                with contextlib.suppress(Exception):
                    self.core.watchdog_expired(
                        f"control loop stalled for {now - since:.3f} s (watchdog)"
                    )
