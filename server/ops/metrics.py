"""The server's Prometheus metrics, on one registry (:data:`REGISTRY`) that ``/metrics``
exposes with ``prometheus-client``.

Anything in the process may feed them: the Zenoh bridge sets the queue backlog and counts
storage failures, retries and protocol violations; the bridge counts the loop faults that
rigs report; sign-in counts failures and throttling. The bridge's own figures come from its
collector (``server.bridge.collector``) at each scrape. Per-rig labels go through
:func:`rig_label`, so a flood of made-up rig ids cannot grow the label set without bound.

Counters are process-wide (a test compares before and after, never absolute values).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Iterable, Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.metrics_core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

REGISTRY = CollectorRegistry(auto_describe=True)

# --- fed by the bridge (server/bridge) -------------------------------------------------------
BRIDGE_QUEUE_BACKLOG = Gauge(
    "rehab_bridge_queue_backlog_samples",
    "Telemetry samples received and not yet stored.",
    registry=REGISTRY,
)
STORAGE_FAILURES = Counter(
    "rehab_storage_write_failures",
    "Database writes of telemetry, events or session state that failed.",
    ["what"],
    registry=REGISTRY,
)
STORAGE_RETRIES = Counter(
    "rehab_storage_write_retries",
    "Retries of failed database writes (the data stays pending until stored).",
    ["what"],
    registry=REGISTRY,
)
PROTOCOL_VIOLATIONS = Counter(
    "rehab_protocol_violations",
    "Messages from a rig that broke the wire protocol and were dropped.",
    ["rig", "kind"],
    registry=REGISTRY,
)
LOOP_FAULTS = Counter(
    "rehab_loop_faults",
    "Faults a rig's control loop latched (the rig went to its safe state).",
    ["rig", "fault"],
    registry=REGISTRY,
)

# --- sign-in (server/auth) ------------------------------------------------------------------
LOGIN_FAILURES = Counter(
    "rehab_login_failures", "Sign-ins refused for a wrong username or password.", registry=REGISTRY
)
LOGIN_THROTTLED = Counter(
    "rehab_login_throttled",
    "Sign-ins answered 429 without checking the password, by what was throttled.",
    ["scope"],
    registry=REGISTRY,
)
AUDIT_SUPPRESSED = Counter(
    "rehab_audit_failed_logins_suppressed",
    "Failed sign-ins not written to the audit trail because of its rate limit.",
    registry=REGISTRY,
)
SESSIONS_ENDED = Counter(
    "rehab_login_sessions_ended",
    "Browser sign-ins ended on the server, by reason.",
    ["reason"],
    registry=REGISTRY,
)

# --- every request (server/app) -------------------------------------------------------------
HTTP_REQUESTS = Histogram(
    "rehab_http_request_seconds",
    "Time to answer an API request, by method and status class.",
    ["method", "status"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0),
    registry=REGISTRY,
)

_RIG = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_MAX_RIGS = 256
_rigs: set[str] = set()
_rigs_lock = threading.Lock()


def rig_label(rig: object) -> str:
    """``rig`` as a label value: a valid rig id among the first 256 seen, else ``"invalid"``
    or ``"other"``."""
    if not isinstance(rig, str) or not _RIG.match(rig):
        return "invalid"
    with _rigs_lock:
        if rig in _rigs:
            return rig
        if len(_rigs) >= _MAX_RIGS:
            return "other"
        _rigs.add(rig)
        return rig


def protocol_violation(rig: object, kind: str) -> None:
    """Count one dropped message of ``rig`` (``kind``: malformed, unknown-session, ...)."""
    PROTOCOL_VIOLATIONS.labels(rig=rig_label(rig), kind=kind[:32]).inc()


def loop_fault(rig: object, fault: str) -> None:
    """Count one fault latched by ``rig``'s control loop."""
    LOOP_FAULTS.labels(rig=rig_label(rig), fault=fault[:32]).inc()


class _Snapshot(Collector):
    """The process registry plus one scrape's own collectors."""

    def __init__(self, extra: Iterable[Metric], collectors: Iterable[Collector]) -> None:
        self.extra = list(extra)
        self.collectors = list(collectors)

    def collect(self) -> Iterator[Metric]:
        yield from REGISTRY.collect()
        yield from self.extra
        for collector in self.collectors:
            yield from collector.collect()


def exposition(db_latency_s: float, bridge: Any | None) -> bytes:
    """The Prometheus text of :data:`REGISTRY`, the database round trip of this scrape and
    the bridge's figures (its ``collector()``, ``server.bridge.collector``)."""
    latency = GaugeMetricFamily("rehab_db_latency_seconds", "Round trip of SELECT 1.")
    latency.add_metric([], db_latency_s)
    make = getattr(bridge, "collector", None)
    collectors: list[Collector] = [make()] if callable(make) else []
    registry = CollectorRegistry(auto_describe=False)
    registry.register(_Snapshot([latency], collectors))
    return generate_latest(registry)
