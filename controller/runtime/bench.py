"""Runtime figures on this machine: loop jitter while streaming, delivery rate and latency."""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import numpy as np
import zenoh
from numpy.typing import NDArray

from controller.protocol import Command, RigKeys, TelemetryFrame, decode
from controller.runtime.link import zenoh_config
from controller.runtime.node import RigNode, simulated_rig, simulated_xy_rig


def _free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def platform_jitter(
    seconds: float = 5.0, period_ns: int = 1_000_000, spin_ns: int = 250_000, prefix: str = ""
) -> dict[str, float]:
    """The same sleep-and-spin wait as the loop (fixed spin ``spin_ns``), with no work at
    all: what the machine itself allows (a virtual machine's scheduler shows here), the
    99th percentile of how late ``sleep`` returns, and the CPU the wait costs (% of a core).
    """
    clock = time.perf_counter_ns
    n = int(seconds * 1e9 / period_ns)
    starts = np.zeros(n, dtype=np.int64)
    late = np.zeros(n, dtype=np.int64)
    cpu0 = time.thread_time()
    deadline = clock() + period_ns
    for i in range(n):
        wake = deadline - spin_ns
        if wake > clock():
            time.sleep(max(0, wake - clock()) / 1e9)
            late[i] = clock() - wake
        while clock() < deadline:
            pass
        starts[i] = clock()
        deadline += period_ns
    cpu = 100.0 * (time.thread_time() - cpu0) / seconds
    jitter = np.abs(np.diff(starts) - period_ns) / 1000.0
    p = prefix or "platform_"
    return {
        f"{p}jitter_p50_us": float(np.percentile(jitter, 50)),
        f"{p}jitter_p99_us": float(np.percentile(jitter, 99)),
        f"{p}jitter_max_us": float(np.max(jitter)),
        f"{p}sleep_late_p99_us": float(np.percentile(late, 99)) / 1000.0,
        f"{p}cpu_pct": cpu,
    }


def machine_reference(repeats: int = 300) -> dict[str, float]:
    """A fixed piece of interpreter work (summing ``range(1000)``, µs) timed ``repeats``
    times: its fastest run is this machine's speed, its median what the host's other load
    leaves of it. Figures taken on two days (or two machines) compare through it: a host
    twice as slow doubles every µs of the tick."""
    clock = time.perf_counter_ns
    runs = np.zeros(repeats, dtype=np.int64)
    for i in range(repeats):
        t0 = clock()
        sum(range(1000))
        runs[i] = clock() - t0
    return {
        "machine_ref_min_us": float(np.min(runs)) / 1000.0,
        "machine_ref_p50_us": float(np.percentile(runs, 50)) / 1000.0,
    }


def spin_sweep(
    seconds: float = 2.0, spins_us: tuple[int, ...] = (0, 20, 50, 100, 250)
) -> dict[str, float]:
    """:func:`platform_jitter` at 1 kHz for each fixed spin: how much spin this machine needs
    for the jitter it gives, and what the spin costs. Run with 1 µs timer slack, as the
    loop does."""
    from controller.runtime.loop import realtime_setup

    out: dict[str, float] = {}
    result: list[dict[str, float]] = []

    def run() -> None:
        realtime_setup()
        for spin in spins_us:
            result.append(platform_jitter(seconds, spin_ns=spin * 1000, prefix=f"spin{spin}_"))

    worker = threading.Thread(target=run, name="spin-sweep")
    worker.start()
    worker.join()
    for figures in result:
        out.update(figures)
    return out


def _cpu(node: RigNode) -> tuple[float, float, float]:
    """Wall clock, the loop thread's CPU time and the process's CPU time (s)."""
    return time.monotonic(), node.loop.thread_cpu_s, time.process_time()


def _share(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float]:
    """Loop-thread and whole-process CPU share between two :func:`_cpu` readings (% of a
    core)."""
    wall = max(1e-9, b[0] - a[0])
    return 100.0 * (b[1] - a[1]) / wall, 100.0 * (b[2] - a[2]) / wall


def tick_work(ticks: int = 3000, paced_ticks: int = 1000) -> dict[str, float]:
    """``ControlCore.tick()`` alone on the simulated rig in a running session, timed tick
    by tick (µs): the work the loop does per period, without the wait. Back to back
    (``tick_work_*``), then ``paced_ticks`` more each after a 1 ms sleep, as in the loop but
    with no other thread (``tick_work_paced_*``, thread CPU time): what a tick costs when
    the caches went cold in between (other processes ran on the core), which no interpreter
    lock explains. ``rig_io_*`` and ``rig_io_paced_*`` time the simulated rig's read and
    write alone (no controller), the same two ways: the floor the tick stands on."""
    from controller.law.presets import SIM_DEFAULT
    from controller.runtime.core import ControlCore
    from controller.runtime.node import DEFAULT_EXERCISE

    rig = simulated_rig("passive")
    core = ControlCore("tick", rig, SIM_DEFAULT, DEFAULT_EXERCISE)
    core.warm_up()
    rig.enable()
    core.submit_command(Command(command_id="t", kind="start", session_id="tick"))
    for _ in range(200):
        core.tick()
    clock = time.perf_counter_ns
    work = np.zeros(ticks, dtype=np.int64)
    for i in range(ticks):
        t0 = clock()
        core.tick()
        work[i] = clock() - t0
        core.handoff.clear()
    cpu = time.thread_time_ns
    paced = np.zeros(paced_ticks, dtype=np.int64)
    for i in range(paced_ticks):
        time.sleep(1e-3)
        t0 = cpu()
        core.tick()
        paced[i] = cpu() - t0
        core.handoff.clear()
    # The floor under the paced tick: the simulated rig's own read and write (its physics,
    # its patient), with no controller at all, back to back and paced the same way.
    rig_b2b = np.zeros(paced_ticks, dtype=np.int64)
    rig_paced = np.zeros(paced_ticks, dtype=np.int64)
    zero = np.zeros(2)
    for i in range(paced_ticks):
        t0 = cpu()
        rig.read()
        rig.write(zero)
        rig_b2b[i] = cpu() - t0
    for i in range(paced_ticks):
        time.sleep(1e-3)
        t0 = cpu()
        rig.read()
        rig.write(zero)
        rig_paced[i] = cpu() - t0
    out = _percentiles("tick_work", work)
    out.update(_percentiles("tick_work_paced", paced))
    out.update(_percentiles("rig_io", rig_b2b))
    out.update(_percentiles("rig_io_paced", rig_paced))
    return out


def _percentiles(name: str, ns: NDArray[np.int64]) -> dict[str, float]:
    """p50, p99 and max of nanoseconds, in µs, keys ``{name}_p50_us`` …"""
    us = ns / 1000.0 if ns.size else np.zeros(1)
    return {
        f"{name}_p50_us": float(np.percentile(us, 50)),
        f"{name}_p99_us": float(np.percentile(us, 99)),
        f"{name}_max_us": float(np.max(us)),
    }


def bench_rates(
    seconds: float = 20.0, rates: tuple[float, ...] = (1000.0, 4000.0)
) -> dict[str, Any]:
    """:func:`bench_runtime` at each rate, keys prefixed ``r{rate}_`` (replays at 1 kHz
    only)."""
    out: dict[str, Any] = {}
    for rate in rates:
        figures = bench_runtime(seconds, rate, replays=rate == 1000.0)
        out.update({f"r{rate:.0f}_{key}": value for key, value in figures.items()})
    return out


def bench_runtime(
    duration: float = 60.0, rate_hz: float = 1000.0, *, replays: bool = True
) -> dict[str, Any]:
    """Run a simulated rig idle for a while, then for ``duration`` s in a session while a
    second Zenoh peer on loopback subscribes to its telemetry; report the loop's work,
    jitter and overruns, its CPU share idle and streaming (the loop thread alone, and the
    whole process, which includes the subscribing peer), the frames and samples per second
    received and the step-to-arrival latency."""
    endpoint = _free_endpoint()
    keys = RigKeys("bench")
    rig = simulated_rig("passive", rate_hz=rate_hz)
    node = RigNode("bench", rig, rate_hz=rate_hz, listen=[endpoint])
    stamps: dict[int, int] = {}
    original = node.core.tick
    # the tick's own CPU time while streaming: its wall time less this is time the loop
    # thread was off the CPU inside the tick (preempted, or waiting for the interpreter)
    tick_cpu = np.zeros(int(duration * rate_hz * 1.2) + 1000, dtype=np.int64)
    tick_wall = np.zeros_like(tick_cpu)
    counted = [0]
    thread_ns, clock = time.thread_time_ns, time.perf_counter_ns

    def stamped_tick() -> None:
        if not node.core.running:
            stamps[node.core.seq] = clock()
            original()
            return
        w0 = clock()
        stamps[node.core.seq] = w0
        c0 = thread_ns()
        original()
        c1, w1 = thread_ns(), clock()
        i = counted[0]
        if i < tick_cpu.size:
            tick_cpu[i], tick_wall[i] = c1 - c0, w1 - w0
            counted[0] = i + 1

    node.core.tick = stamped_tick  # type: ignore[method-assign]
    arrivals: list[tuple[int, int, int]] = []
    lock = threading.Lock()

    def on_frame(sample: zenoh.Sample) -> None:
        now = time.perf_counter_ns()
        frame = decode(str(sample.key_expr), sample.payload.to_bytes())
        if isinstance(frame, TelemetryFrame):
            with lock:
                arrivals.append((frame.first_seq, frame.last_seq, now))

    with node, zenoh.open(zenoh_config(connect=[endpoint])) as session:
        sub = session.declare_subscriber(keys.telemetry, on_frame)
        time.sleep(1.0)
        idle_from = _cpu(node)
        time.sleep(min(10.0, max(2.0, duration / 4)))
        idle_loop_cpu, idle_process_cpu = _share(idle_from, _cpu(node))
        idle_spin = node.loop.spin() / 1000.0  # what an idle loop spins (idle_spin_us)
        node.core.submit_command(Command(command_id="b", kind="start", session_id="bench"))
        start_ticks, start_overruns = node.loop.stats.ticks, node.loop.stats.overruns
        start_missed = node.loop.stats.missed
        with lock:
            arrivals.clear()
        t0 = time.monotonic()
        stream_from = _cpu(node)
        time.sleep(duration)
        stream_loop_cpu, stream_process_cpu = _share(stream_from, _cpu(node))
        elapsed = time.monotonic() - t0
        summary = node.loop.stats.summary()
        ticks = node.loop.stats.ticks - start_ticks
        overruns = node.loop.stats.overruns - start_overruns
        missed = node.loop.stats.missed - start_missed
        sub.undeclare()
        realtime = dict(node.loop.realtime)
        stream_spin = node.loop.spin() / 1000.0
        extra = (
            _with_replays(node, session, keys, min(10.0, max(2.0, duration / 3))) if replays else {}
        )
    with lock:
        got = list(arrivals)
    latencies = []
    samples = 0
    for first, last, now in got:
        samples += last - first + 1
        for seq in range(first, last + 1):
            if seq in stamps:
                latencies.append((now - stamps[seq]) / 1e6)
    lat = np.array(latencies) if latencies else np.zeros(1)
    # The newest sample of a frame waits least; the oldest waits a frame length more.
    newest = np.array([(now - stamps[last]) / 1e6 for _, last, now in got if last in stamps])
    return {
        "loop_rate_hz": rate_hz,
        "loop_seconds": elapsed,
        "loop_ticks": ticks,
        "loop_jitter_p50_us": summary["jitter_p50_us"],
        "loop_jitter_p99_us": summary["jitter_p99_us"],
        "loop_jitter_max_us": summary["jitter_max_us"],
        "loop_work_p50_us": summary["work_p50_us"],
        "loop_work_p99_us": summary["work_p99_us"],
        "loop_work_max_us": summary["work_max_us"],
        **_percentiles("loop_work_cpu", tick_cpu[: counted[0]]),
        "loop_work_offcpu_p99_us": float(
            np.percentile((tick_wall - tick_cpu)[: max(1, counted[0])], 99) / 1000.0
        ),
        "loop_cpu_idle_pct": idle_loop_cpu,
        "loop_cpu_streaming_pct": stream_loop_cpu,
        "process_cpu_idle_pct": idle_process_cpu,
        "process_cpu_streaming_pct": stream_process_cpu,
        "loop_spin_idle_us": idle_spin,
        "loop_spin_streaming_us": stream_spin,
        "loop_sched_fifo": float(bool(realtime.get("sched_fifo"))),
        "loop_timer_slack_1us": float(bool(realtime.get("timer_slack_1us"))),
        "loop_overruns": overruns,
        "loop_missed_periods": missed,
        "frames_per_s": len(got) / elapsed,
        "samples_per_s": samples / elapsed,
        "delivery_latency_p50_ms": float(np.percentile(lat, 50)),
        "delivery_latency_p99_ms": float(np.percentile(lat, 99)),
        "frame_latency_p50_ms": float(np.percentile(newest, 50)) if newest.size else 0.0,
        "frame_latency_p99_ms": float(np.percentile(newest, 99)) if newest.size else 0.0,
        **extra,
    }


def _with_replays(node: RigNode, session: Any, keys: RigKeys, seconds: float) -> dict[str, float]:
    """The loop's jitter while 10 peers keep asking for replays of 10⁶ samples of the
    running session (answered on the rig's low-priority replay thread, bounded)."""
    from controller.protocol import ReplayRequest, encode

    halt = threading.Event()
    got = [0]
    lock = threading.Lock()

    def ask() -> None:
        request = encode(ReplayRequest(from_seq=0, to_seq=1_000_000, session_id="bench"))
        while not halt.is_set():
            replies = session.get(
                keys.replay,
                payload=request,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=5.0,
            )
            n = sum(1 for reply in replies if reply.ok is not None)
            with lock:
                got[0] += n
            time.sleep(0.05)

    threads = [threading.Thread(target=ask, daemon=True) for _ in range(10)]
    start_overruns = node.loop.stats.overruns
    for t in threads:
        t.start()
    time.sleep(seconds)  # the stats window (10 000 ticks) then holds this phase only
    summary = node.loop.stats.summary()
    overruns = node.loop.stats.overruns - start_overruns
    halt.set()
    for t in threads:
        t.join(timeout=10.0)
    return {
        "replay_loop_jitter_p99_us": summary["jitter_p99_us"],
        "replay_loop_jitter_max_us": summary["jitter_max_us"],
        "replay_loop_overruns": float(overruns),
        "replay_frames_per_s": got[0] / seconds,
    }


def _session_figures(node: RigNode, seconds: float, prefix: str) -> dict[str, float]:
    """A session on ``node`` for ``seconds``: its loop's figures over the last ticks."""
    node.core.submit_command(Command(command_id=f"b-{prefix}", kind="start", session_id=prefix))
    start = node.core.ticks
    time.sleep(seconds)
    ticks = node.core.ticks - start
    stats = node.loop.stats
    summary = stats.summary(last=min(ticks, 10000))
    out = {f"{prefix}_{key}": value for key, value in summary.items()}
    out[f"{prefix}_ticks"] = float(ticks)
    out[f"{prefix}_overruns"] = float(stats.overruns)
    out[f"{prefix}_missed"] = float(stats.missed)
    out[f"{prefix}_running_at_end"] = float(node.core.running)
    return out


def bench_hardware(
    rig_file: str, seconds: float = 20.0, *, simulate: bool = True
) -> dict[str, Any]:
    """The loop on the rig of ``rig_file`` (the HIL bench's simulated CiA 402 drives and
    Net F/T with ``simulate``): tick work and period jitter with the CANopen and UDP I/O
    in the tick, the SYNC period as the drives receive it, overruns at the file's rate;
    then the simulated rig's figures (of the file's kinematics) over the same time, beside
    them."""
    from controller.hardware.run import open_hardware, runtime_limits

    out: dict[str, Any] = machine_reference()
    # the bench's simulated drives home themselves (a gantry's incremental encoders); a real
    # rig is homed by its engineer (rehab controller --home), never by a benchmark
    with open_hardware(rig_file, simulate=simulate, process=True, home=simulate) as setup:
        node = RigNode(
            setup.rig_file.rig.id,
            setup.rig,
            limits=runtime_limits(setup.rig_file, overrun_streak=1_000_000),
            rate_hz=setup.rig_file.rate_hz,
            listen=[_free_endpoint()],
            loop_options={"switch_hold_s": 0.0} if simulate else None,
        )
        with node:
            out.update(_session_figures(node, seconds, "hardware"))
            out["hardware_stop_reason"] = node.core.stop_reason
            bus = setup.driver.bus
            out["hardware_answers_late"] = float(bus.late)
            out["hardware_answers_waited"] = float(bus.waited)
            if setup.bench_process is not None:
                jitter = setup.bench_process.sync_jitter_us()
                out.update({f"hardware_{k}": v for k, v in jitter.items()})
        kind = node.core.kinematics.name
    twin = simulated_xy_rig("passive") if kind == "xy" else simulated_rig("passive")
    with RigNode("bench-sim", twin, listen=[_free_endpoint()]) as node:
        out.update(_session_figures(node, seconds, "simulated"))
    return out
