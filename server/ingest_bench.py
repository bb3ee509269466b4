"""Ingest benchmark: N rigs streaming 1 kHz telemetry into one server (bridge + database).

The rigs are a publisher subprocess replaying real simulated telemetry at the rigs' pace
(one 50-sample frame per rig every 50 ms) on loopback; the server side is the real
:class:`~server.bridge.service.Bridge` writing chunks to the real database. Reports the
sustained samples per second (with more rigs than the machine can take: the ingest ceiling),
the worst ingest lag, the bytes stored per sample and the time to read a 30-minute
session's plot series and its full-rate samples; and, before the ingest, the chunk codecs
compared on the same recorded session (bytes per sample, encode/decode µs per sample, CPU
time: codec 1 and codec 2 at several zstandard levels). ``--codec 1`` runs the ingest with
the bridge writing codec 1, for a ceiling of the old codec on the same machine.

    python -m server.ingest_bench --rigs 20 --seconds 10
    python -m server.ingest_bench --codec-table-only
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import socket
import tempfile
import time
import uuid
import zlib
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import SecretStr
from sqlalchemy import func, select

from controller.protocol import RigKeys, TelemetryFrame, encode


def _recorded(seconds: float = 10.0) -> np.ndarray:
    """Telemetry of a simulated session (tremor patient), SAMPLE_DTYPE."""
    from server.demo import simulated_samples

    samples: np.ndarray = simulated_samples("tremor", 0.03, seconds)
    return samples


def _cpu_us_per_sample(fn: Any, samples: int) -> float:
    """CPU µs per sample of ``fn()`` (this process, best of three)."""
    best = math.inf
    for _ in range(3):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return best / samples * 1e6


def _codec_row(chunks: list[np.ndarray], codec: int, level: int | None) -> dict[str, Any]:
    from server.sessions import store

    def encode(c: np.ndarray) -> bytes:
        return store.encode_chunk_v1(c) if codec == 1 else store.encode_chunk(c)[0]

    def summary(c: np.ndarray) -> bytes:
        if codec == 1:
            return zlib.compress(store.read_summary(store.summarise(c)).tobytes(), 6)
        return store.summarise(c)

    if level is not None:
        store._ZSTD_LEVEL = level
    n = sum(c.size for c in chunks)
    data = [encode(c) for c in chunks]
    stored = sum(map(len, data))
    return {
        "codec": codec,
        "zstd_level": level,
        "chunk_samples": max(c.size for c in chunks),
        "bytes_per_sample": (stored + sum(len(summary(c)) for c in chunks)) / n,
        "bytes_per_sample_data_only": stored / n,
        "encode_us_per_sample": _cpu_us_per_sample(lambda: [encode(c) for c in chunks], n),
        "decode_us_per_sample": _cpu_us_per_sample(
            lambda: [
                store.decode_chunk(d, int(c["seq"][0]), c.size, float(c["t"][0]))
                for d, c in zip(data, chunks, strict=True)
            ],
            n,
        ),
    }


def codec_table(
    samples: np.ndarray | None = None, sizes: tuple[int, ...] = (500, 1000)
) -> list[dict[str, Any]]:
    """Codec 1 and codec 2 (zstandard levels 1, 3, 6, 9) on the chunks of a recorded
    session: bytes per sample (chunk data, and with the summary), encode and decode CPU µs
    per sample (best of three passes). 500 samples is what the bridge writes at 1 kHz (it
    flushes a session every 0.5 s), 1000 its largest chunk."""
    from server.sessions import store

    base = _recorded() if samples is None else samples
    default = store._ZSTD_LEVEL
    rows: list[dict[str, Any]] = []
    try:
        for size in sizes:
            chunks = [base[lo : lo + size] for lo in range(0, base.size, size)]
            rows.append(_codec_row(chunks, 1, None))
            rows.extend(_codec_row(chunks, 2, level) for level in (1, 3, 6, 9))
    finally:
        store._ZSTD_LEVEL = default
    return rows


def publish(
    endpoint: str,
    sessions: list[tuple[str, str]],
    seconds: float,
    ready: Any,
    serve: bool = False,
    linger: float = 0.0,
) -> None:
    """The rigs: one 50-sample frame per session every 50 ms for ``seconds`` (run it in a
    process of its own; it may be terminated). With ``serve`` each rig also declares its
    liveliness token and answers replays of anything it published, as a controller's journal
    does (frame ``k`` is the same samples each time it is made), for ``linger`` s more after
    the last frame (a rig's journal outlives its stream until the server has stored it)."""
    import zenoh

    from controller.protocol.transport import zenoh_config

    base = _recorded()
    published = [0]  # frames sent per rig so far

    def frame(k: int, rig: str, session: str, lo: int = 0, hi: int = 1 << 62) -> bytes:
        at = (k * 50) % (base.size - 50)
        chunk = base[at : at + 50].copy()
        chunk["seq"] = np.arange(k * 50, k * 50 + 50)
        chunk["t"] = chunk["seq"] * 1e-3
        chunk = chunk[(chunk["seq"] >= lo) & (chunk["seq"] <= hi)]
        return encode(TelemetryFrame(rig, session, chunk))

    def replayer(rig: str, session: str) -> Any:
        def on_query(query: Any) -> None:
            from controller.protocol import ReplayRequest, decode

            request = decode(RigKeys(rig).replay, query.payload.to_bytes())
            assert isinstance(request, ReplayRequest)
            held = published[0] * 50 - 1
            first, last = request.from_seq // 50, min(request.to_seq, held) // 50
            for k in range(first, last + 1):
                lo, hi = request.from_seq, min(request.to_seq, held)
                query.reply(RigKeys(rig).replay, frame(k, rig, session, lo, hi))

        return on_query

    with zenoh.open(zenoh_config(connect=[endpoint])) as z:
        pubs = [z.declare_publisher(RigKeys(rig).telemetry) for rig, _ in sessions]
        if serve:
            kept: list[Any] = [z.liveliness().declare_token(RigKeys(r).alive) for r, _ in sessions]
            kept += [z.declare_queryable(RigKeys(r).replay, replayer(r, s)) for r, s in sessions]
        ready.set()
        frames = int(seconds / 0.05)
        start = time.perf_counter()
        for k in range(frames):
            for (rig, session), pub in zip(sessions, pubs, strict=True):
                pub.put(frame(k, rig, session))
            published[0] = k + 1
            wait = start + (k + 1) * 0.05 - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        time.sleep(linger)


_publisher = publish


def seed_sessions(db: Any, rigs: int, stage_id: int | None = None) -> list[tuple[str, str]]:
    """Rigs ``bench-00`` … and a running session on each (of a patient ``BENCH``, at stage
    ``stage_id`` or a new stage ``B``): the ``(rig id, session id)`` pairs to publish to."""
    from server.patients.models import Patient
    from server.rigs.models import Rig
    from server.sessions.models import TherapySession
    from server.stages.models import Stage

    sessions = [(f"bench-{i:02d}", str(uuid.uuid4())) for i in range(rigs)]
    with db.sessions() as session:
        if stage_id is None:
            stage = Stage(code="B", name="bench", params={"a_h": 0.03})
            session.add(stage)
            session.flush()
            stage_id = stage.id
        patient = Patient(code="BENCH", name="bench", stage_id=stage_id)
        session.add(patient)
        session.flush()
        session.add_all([Rig(id=rig) for rig, _ in sessions])
        session.flush()
        running = {"patient_id": patient.id, "state": "running", "first_seq": 0}
        session.add_all(
            [
                TherapySession(id=sid, rig_id=rig, exercise={}, params={}, **running)
                for rig, sid in sessions
            ]
        )
        session.commit()
    return sessions


def stored_ranges(db: Any) -> dict[str, tuple[int, int, int, int]]:
    """Per session: the chunks stored, their samples, the lowest and the highest seq (a
    session stored exactly once from 0 has ``samples == highest + 1``)."""
    from server.sessions.models import TelemetryChunk

    with db.sessions() as s:
        rows = s.execute(
            select(
                TelemetryChunk.session_id,
                func.count(),
                func.sum(TelemetryChunk.n),
                func.min(TelemetryChunk.first_seq),
                func.max(TelemetryChunk.last_seq),
            ).group_by(TelemetryChunk.session_id)
        ).all()
    return {r[0]: (int(r[1]), int(r[2]), int(r[3]), int(r[4])) for r in rows}


def _write_codec_1() -> None:
    """Make the bridge of this process write codec 1 (for ``--codec 1`` only)."""
    import server.bridge.writer as bridge_service
    from server.sessions import store

    def encode_v1(samples: np.ndarray) -> tuple[bytes, float, float]:
        return store.encode_chunk_v1(samples), float(samples["t"][0]), float(samples["t"][-1])

    def summarise_v1(samples: np.ndarray) -> bytes:
        return zlib.compress(store.read_summary(store.summarise(samples)).tobytes(), 6)

    setattr(bridge_service, "encode_chunk", encode_v1)  # noqa: B010 (the bridge's own names)
    setattr(bridge_service, "summarise", summarise_v1)  # noqa: B010
    setattr(bridge_service, "CODEC", 1)  # noqa: B010


def run(
    rigs: int = 20, seconds: float = 30.0, database_url: str | None = None, codec: int = 2
) -> dict[str, Any]:
    from server.bridge.service import Bridge
    from server.db import Database
    from server.migrate import upgrade
    from server.sessions.models import TelemetryChunk, TherapySession
    from server.sessions.service import load_samples, series
    from server.settings import Settings

    if codec == 1:
        _write_codec_1()
    tmp = Path(tempfile.mkdtemp(prefix="rehab-bench-"))
    url = database_url or f"sqlite:///{tmp / 'bench.db'}"
    upgrade(url)
    db = Database(url)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    sessions = seed_sessions(db, rigs)
    # The publisher may take longer than the 15 s grace to start on a loaded machine; its
    # rigs are silent until then (a rig is alive while it speaks: server.bridge.presence).
    settings = Settings(
        database_url=url,
        secret_key=SecretStr("b" * 40),
        zenoh_listen=[endpoint],
        rig_lost_grace_s=3600.0,
    )
    bridge = Bridge(settings, db).start()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=publish, args=(endpoint, sessions, seconds, ready))
    proc.start()
    ready.wait(60)
    time.sleep(1.0)
    stored0, t0 = bridge.counters.samples_stored, time.monotonic()
    write0 = bridge.counters.db_write_seconds
    cpu0 = time.process_time()
    worst_lag = 0.0
    while proc.is_alive():
        time.sleep(0.2)
        worst_lag = max(worst_lag, bridge.ingest_lag())
    elapsed = time.monotonic() - t0
    cpu = time.process_time() - cpu0
    stored = bridge.counters.samples_stored - stored0
    write_s = bridge.counters.db_write_seconds - write0
    time.sleep(1.5)
    bridge.stop()
    with db.sessions() as session:
        codecs = sorted(set(session.scalars(select(TelemetryChunk.codec))))
        data_bytes = session.scalar(select(func.sum(func.length(TelemetryChunk.data)))) or 0
        summary_bytes = session.scalar(select(func.sum(func.length(TelemetryChunk.summary)))) or 0
        total = session.scalar(select(func.sum(TelemetryChunk.n))) or 1
        chunk_samples = session.scalar(select(func.avg(TelemetryChunk.n))) or 0
        first = session.get(TherapySession, sessions[0][1])
        assert first is not None
        # A 30-minute session: the same chunks written 1800 times over (1 s each).
        long_id = str(uuid.uuid4())
        session.add(
            TherapySession(
                id=long_id,
                patient_id=first.patient_id,
                rig_id=sessions[0][0],
                exercise={},
                params={},
                state="completed",
            )
        )
        chunks = list(
            session.scalars(
                select(TelemetryChunk)
                .where(TelemetryChunk.session_id == sessions[0][1])
                .order_by(TelemetryChunk.first_seq)
            )
        )
        k = 0
        while k < 1_800_000:
            for c in chunks:
                session.add(
                    TelemetryChunk(
                        session_id=long_id,
                        first_seq=k,
                        last_seq=k + c.n - 1,
                        n=c.n,
                        t0=k * 1e-3,
                        t1=(k + c.n - 1) * 1e-3,
                        codec=c.codec,
                        data=c.data,
                        summary=c.summary,
                    )
                )
                k += c.n
                if k >= 1_800_000:
                    break
        session.commit()
        start = time.perf_counter()
        plot = series(session, long_id, 2000)
        series_s = time.perf_counter() - start
        start = time.perf_counter()
        full = load_samples(session, long_id)
        full_s = time.perf_counter() - start
    db.engine.dispose()
    rate = stored / elapsed
    return {
        "ingest_rigs": rigs,
        "ingest_seconds": elapsed,
        "ingest_samples_per_s": rate,
        "ingest_target_samples_per_s": rigs * 1000.0,
        "ingest_kept_up": rate >= 0.98 * rigs * 1000.0,
        "ingest_worst_lag_s": worst_lag,
        "server_cpu_share": cpu / elapsed,
        "server_cpu_us_per_sample": cpu / max(stored, 1) * 1e6,  # all threads, this process
        "db_write_us_per_sample": write_s / max(stored, 1) * 1e6,
        "codec": codecs,
        "chunk_samples_mean": float(chunk_samples),
        "bytes_per_sample": (data_bytes + summary_bytes) / total,
        "bytes_per_sample_data_only": data_bytes / total,
        "history_series_30min_s": series_s,
        "history_series_points": len(plot["t"]),
        "history_full_30min_s": full_s,
        "history_full_samples": int(full.size),
        "database": url.split(":", 1)[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rigs", type=int, default=20)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--database-url", default=None)
    parser.add_argument("--codec", type=int, choices=(1, 2), default=2, help="the bridge writes")
    parser.add_argument("--codec-table-only", action="store_true", help="no ingest run")
    args = parser.parse_args()
    report: dict[str, Any] = {"codecs": codec_table()}
    if not args.codec_table_only:
        report["ingest"] = run(args.rigs, args.seconds, args.database_url, args.codec)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
