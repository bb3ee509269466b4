"""The bridge's side of Zenoh: the server's session (mutual TLS and the ACL), the
subscriptions to what rigs publish, the server's liveliness token, requests that wait for
their acknowledgement, and the puts and replay queries the bridge makes.

Callbacks only decode and hand the message on (``sink``): the bridge's worker thread owns
everything else. A key or payload that does not decode is counted and dropped here.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from controller.protocol import (
    ALL_RIGS_ALIVE,
    SERVER_ALIVE,
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    ProtocolError,
    RigKeys,
    StoredAck,
    decode,
    encode,
    parse_key,
)
from controller.protocol.transport import require_identity, zenoh_config
from server.bridge.shard import Shard
from server.settings import Settings

log = logging.getLogger("rehab.bridge")
#: What the server subscribes to: everything a rig publishes but its liveliness token (a
#: token is no sign of life, server.bridge.presence).
RIG_KEYS = ("telemetry", "status", "event", "config/ack", "command/ack")
REPLAY_TIMEOUT_S = 10.0  # s a replay query waits for the rig's answer

Sink = Callable[[str, str, Any], None]  # (kind, rig, decoded message)
Refuse = Callable[[str, str], None]  # (rig or "invalid", kind): counted, dropped


class Waiter:
    """One request waiting for its acknowledgement."""

    def __init__(self) -> None:
        self.done = threading.Event()
        self.reply: Any = None


class BusAdapter:
    """Open with :meth:`open`, close with :meth:`close`."""

    def __init__(self, settings: Settings, sink: Sink, refuse: Refuse) -> None:
        self.settings = settings
        self.sink = sink
        self.refuse = refuse
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._waiters: dict[str, Waiter] = {}
        self._queriers: dict[str, Any] = {}  # rig → its replay querier (matching status)
        self.shard: Shard | None = None  # the rigs heard (server.bridge.shard); None: all
        self._followed: set[str] = set()  # rigs subscribed to one by one
        self._lock = threading.Lock()

    def open(self) -> None:
        s = self.settings
        # Mutual TLS and the ACL when REHAB_PKI_DIR is set (the `rehab server` command
        # refuses to start without it outside demo mode).
        identity, rigs = require_identity(s.pki_dir or None, "server", demo=True)
        self.session = zenoh.open(
            zenoh_config(
                s.zenoh_mode, s.zenoh_listen, s.zenoh_connect, identity=identity, rigs=rigs
            )
        )

    def subscribe(self, shard: Shard | None = None) -> None:
        """Start hearing rigs and declare the server's liveliness token: every rig, or only
        the rigs of ``shard`` (server.bridge.shard): those named, or those whose liveliness
        token appears and hashes to it (each seen one is handed to the sink as
        ``("rig", rig, None)``; the worker calls :meth:`follow`)."""
        z = self.session
        assert z is not None
        self.shard = shard
        if shard is None or shard.everything:
            self._declared = [
                z.declare_subscriber(f"rehab/rig/*/{k}", self._on_sample) for k in RIG_KEYS
            ]
        else:
            for rig in sorted(shard.rigs):
                self.follow(rig)
            if not shard.rigs:
                self._declared.append(
                    z.liveliness().declare_subscriber(ALL_RIGS_ALIVE, self._on_alive, history=True)
                )
        self._declared.append(z.liveliness().declare_token(SERVER_ALIVE))

    def follow(self, rig: str) -> bool:
        """Subscribe to what ``rig`` publishes (once; a rig of another shard is refused):
        whether it is followed now."""
        z = self.session
        if z is None or (self.shard is not None and not self.shard.owns(rig)):
            return False
        with self._lock:
            if rig in self._followed:
                return True
            self._followed.add(rig)
        subs = [z.declare_subscriber(f"rehab/rig/{rig}/{k}", self._on_sample) for k in RIG_KEYS]
        self._declared.extend(subs)
        return True

    @property
    def followed(self) -> set[str]:
        """The rigs subscribed to one by one (a shard's)."""
        with self._lock:
            return set(self._followed)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        """A rig's liveliness token: a rig of this shard is followed from now on."""
        if sample.kind != zenoh.SampleKind.PUT:
            return  # a rig that left stays followed: its journal is replayed when it is back
        try:
            rig, _ = parse_key(str(sample.key_expr))
        except ValueError:
            self.refuse("invalid", "bad-key")
            return
        if self.shard is not None and self.shard.owns(rig) and rig not in self._followed:
            self.sink("rig", rig, None)

    def close(self) -> None:
        for item in self._declared:
            try:
                item.undeclare()
            except Exception:  # already gone with the session
                log.debug("undeclare failed", exc_info=True)
        if self.session is not None:
            self.session.close()
            self.session = None

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            rig, kind = parse_key(key)
        except ValueError:
            self.refuse("invalid", "bad-key")
            return
        try:
            message = decode(key, sample.payload.to_bytes())
        except (ProtocolError, ValueError):
            self.refuse(rig, "malformed")
            return
        if isinstance(message, (CommandAck, ConfigAck)):
            rid = message.command_id if isinstance(message, CommandAck) else message.request_id
            with self._lock:
                waiter = self._waiters.get(rid)
            if waiter is not None:
                waiter.reply = message
                waiter.done.set()
        self.sink(kind, rig, message)

    def request(self, key: str, message: Command | ConfigRequest, rid: str, timeout: float) -> Any:
        """Put ``message`` and wait for the acknowledgement with id ``rid``
        (``TimeoutError`` if none comes within ``timeout`` s)."""
        assert self.session is not None
        waiter = Waiter()
        with self._lock:
            self._waiters[rid] = waiter
        try:
            self.session.put(key, encode(message))
            if not waiter.done.wait(timeout):
                raise TimeoutError(f"no acknowledgement from the rig within {timeout:g} s")
            return waiter.reply
        finally:
            with self._lock:
                self._waiters.pop(rid, None)

    def stored(self, rig: str, session_id: str, up_to_seq: int) -> None:
        """Tell the rig every sample of the session up to ``up_to_seq`` is stored."""
        if self.session is not None:
            ack = StoredAck(session_id=session_id, up_to_seq=up_to_seq)
            self.session.put(RigKeys(rig).stored, encode(ack))

    def querier(self, rig: str) -> Any:
        """The rig's replay querier (its matching status tells an answer from no rig)."""
        querier = self._queriers.get(rig)
        if querier is None:
            assert self.session is not None
            querier = self._queriers[rig] = self.session.declare_querier(
                RigKeys(rig).replay,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=REPLAY_TIMEOUT_S,
            )
        return querier
