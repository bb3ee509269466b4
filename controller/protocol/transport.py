"""How every process reaches the bus: a Zenoh configuration with explicit endpoints and
multicast scouting off (a clinic network is configured, never discovered)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh


def zenoh_config(
    mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> zenoh.Config:
    """A Zenoh configuration in ``mode`` (peer, client or router) with these endpoints."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {mode!r} must be peer, client or router")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf
