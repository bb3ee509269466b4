"""The bridge's figures for Prometheus, read when ``/metrics`` is scraped: a custom
collector (``prometheus_client``'s ``Collector`` API) over :class:`Counters` and the ingest
state, so nothing is written as exposition text by hand nor parsed back."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client.metrics_core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from server.bridge.service import Bridge

#: ``(name without _total, help, Counters field)`` of the counters.
COUNTERS = (
    ("rehab_ingest_frames", "Telemetry frames received.", "frames"),
    ("rehab_ingest_samples", "Telemetry samples received.", "samples"),
    ("rehab_ingest_samples_stored", "Samples written.", "samples_stored"),
    ("rehab_ingest_chunks", "Chunks written.", "chunks"),
    ("rehab_ingest_gaps", "Gaps detected.", "gaps_detected"),
    ("rehab_ingest_gap_samples_filled", "Samples from replays.", "gap_samples_filled"),
    ("rehab_replay_requests", "Replay queries sent.", "replay_requests"),
    (
        "rehab_replay_failures",
        "Replays without a complete answer (asked again).",
        "replay_failures",
    ),
    ("rehab_messages_malformed", "Dropped messages.", "malformed"),
    ("rehab_db_write_seconds", "Time spent writing chunks.", "db_write_seconds"),
)


class BridgeCollector(Collector):
    """Collects one bridge's figures at each scrape."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge

    def describe(self) -> list[Metric]:
        return []  # collected on demand only (no auto-describe of live figures)

    def collect(self) -> Iterator[Metric]:
        b = self.bridge
        c = b.counters
        for name, text, field in COUNTERS:
            yield CounterMetricFamily(name, text, value=float(getattr(c, field)))
        elapsed = max(1e-9, time.monotonic() - c.started)
        online = sum(1 for live in b.live.values() if live.online)
        gauges = (
            ("rehab_ingest_samples_per_second", "Mean ingest rate.", c.samples / elapsed),
            ("rehab_ingest_lag_seconds", "Oldest unstored sample.", b.ingest_lag()),
            (
                "rehab_rigs_online",
                "Rigs heard (status or telemetry) in the last rig_offline_s.",
                online,
            ),
            ("rehab_sessions_recording", "Sessions being ingested.", len(b.tracks)),
        )
        for name, text, value in gauges:
            yield GaugeMetricFamily(name, text, value=float(value))
