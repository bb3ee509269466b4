"""Mutual TLS and access control on a real Zenoh bus (router and clients on loopback): who
can join, and what each identity can publish, subscribe to, query and declare."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from controller.protocol.keys import SERVER_ALIVE, RigKeys
from controller.protocol.pki import Pki
from controller.protocol.transport import zenoh_config
from tests.security.conftest import Bus, plain_config
from tests.waiting import wait_for

A, B = RigKeys("rig-A"), RigKeys("rig-B")


class Inbox:
    """Collects what a subscriber receives: ``(key, payload)``."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def payloads(self) -> list[bytes]:
        return [p for _, p in self.items]


def settle() -> None:
    """Give declarations time to propagate through the router."""
    time.sleep(0.5)


def delivered(send: Callable[[], None], inbox: Inbox, payload: bytes) -> None:
    """Call ``send`` every 50 ms until ``payload`` is in ``inbox`` (at most 15 s)."""

    def attempt() -> bool:
        if payload in inbox.payloads():
            return True
        send()
        return False

    wait_for(attempt)


def test_an_outsider_without_a_certificate_cannot_connect(bus: Bus, pki: Pki) -> None:
    port = bus.endpoint.rsplit(":", 1)[1]
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain_config("client", [f"tcp/127.0.0.1:{port}"]))
    # TLS that trusts the clinic CA but shows no client certificate: refused too.
    with pytest.raises(zenoh.ZError):
        zenoh.open(plain_config("client", [bus.endpoint], root_ca_certificate=str(pki.ca_cert)))


def test_a_certificate_from_another_ca_cannot_connect(bus: Bus, tmp_path: Path) -> None:
    other = Pki(tmp_path / "other")
    other.init(clinic="elsewhere")
    other.issue("server")  # even the right common name
    ident = other.identity("server").check()
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config("client", connect=[bus.endpoint], identity=ident, rigs=[]))


def test_the_enrolled_identities_talk_as_the_protocol_says(bus: Bus) -> None:
    server, rig = bus.join("server"), bus.join("rig-A")
    at_server, at_rig = Inbox(), Inbox()
    bus.keep(server.declare_subscriber("rehab/rig/*/telemetry", at_server))
    bus.keep(rig.declare_subscriber(A.command, at_rig))
    alive_at_server, alive_at_rig = Inbox(), Inbox()
    bus.keep(server.liveliness().declare_token(SERVER_ALIVE))
    bus.keep(rig.liveliness().declare_token(A.alive))
    # history: tokens declared before the subscription reached the router are seen too
    bus.keep(
        server.liveliness().declare_subscriber("rehab/rig/*/alive", alive_at_server, history=True)
    )
    bus.keep(rig.liveliness().declare_subscriber(SERVER_ALIVE, alive_at_rig, history=True))

    def replay(query: zenoh.Query) -> None:
        query.reply(A.replay, b"frames")

    bus.keep(rig.declare_queryable(A.replay, replay))
    settle()
    # A put is not stored: one sent before the route through the router exists is lost, so
    # send again until it arrives (what is checked is that it may arrive at all).
    delivered(lambda: rig.put(A.telemetry, b"samples"), at_server, b"samples")
    delivered(lambda: server.put(A.command, b"stop"), at_rig, b"stop")
    wait_for(lambda: {k for k, _ in alive_at_server.items} == {A.alive})
    wait_for(lambda: {k for k, _ in alive_at_rig.items} == {SERVER_ALIVE})
    replies = [r.ok.payload.to_bytes() for r in server.get(A.replay, timeout=5.0) if r.ok]
    assert replies == [b"frames"]


def test_another_rig_can_neither_publish_as_this_rig_nor_command_it(bus: Bus) -> None:
    server, rig_a, rig_b = bus.join("server"), bus.join("rig-A"), bus.join("rig-B")
    at_server, at_a = Inbox(), Inbox()
    for suffix in ("telemetry", "status", "event", "config/ack", "command/ack"):
        bus.keep(server.declare_subscriber(f"rehab/rig/*/{suffix}", at_server))
    bus.keep(rig_a.declare_subscriber(A.config_request, at_a))
    bus.keep(rig_a.declare_subscriber(A.command, at_a))
    settle()
    # The paths exist: rig-B's own telemetry reaches the server, the server's commands rig-A.
    delivered(lambda: rig_b.put(B.telemetry, b"own-0"), at_server, b"own-0")
    delivered(lambda: server.put(A.command, b"real-0"), at_a, b"real-0")
    for suffix in ("telemetry", "status", "event", "config/ack", "command/ack"):
        rig_b.put(f"{A.base}/{suffix}", b"forged")
    rig_b.put(A.command, b"estop")
    rig_b.put(A.config_request, b"k1=12000")
    rig_b.put(B.command, b"a rig cannot command itself either")
    # Canaries after the forged puts: rig-B's own telemetry (same session, one link: the
    # router took the forged ones first), then the server's command to rig-A (the router
    # forwards it to rig-A after anything of rig-B's it would have forwarded).
    rig_b.put(B.telemetry, b"own")
    wait_for(lambda: (B.telemetry, b"own") in at_server.items)
    server.put(A.command, b"real")
    wait_for(lambda: b"real" in at_a.payloads())
    assert set(at_a.payloads()) == {b"real-0", b"real"}
    assert {k for k, _ in at_server.items} == {B.telemetry}
    assert set(at_server.payloads()) == {b"own-0", b"own"}


def test_a_rig_cannot_eavesdrop_on_another_rig_nor_query_its_replay(bus: Bus) -> None:
    server, rig_a, rig_b = bus.join("server"), bus.join("rig-A"), bus.join("rig-B")
    spy = Inbox()
    bus.keep(rig_b.declare_subscriber(f"{A.base}/**", spy))
    bus.keep(rig_b.declare_subscriber("rehab/**", spy))
    asked: list[str] = []

    def replay(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(A.replay, b"frames")

    bus.keep(rig_a.declare_queryable(A.replay, replay))
    own, at_server, canary = Inbox(), Inbox(), Inbox()
    bus.keep(rig_a.declare_subscriber(A.config_request, own))
    bus.keep(server.declare_subscriber(A.telemetry, at_server))
    bus.keep(rig_b.declare_subscriber(B.command, canary))  # what rig-B may hear
    settle()
    delivered(lambda: server.put(B.command, b"canary-0"), canary, b"canary-0")
    server.put(A.config_request, b"params")
    delivered(lambda: rig_a.put(A.telemetry, b"samples"), at_server, b"samples")
    wait_for(lambda: own.payloads() == [b"params"])
    replies = [r for r in rig_b.get(A.replay, timeout=1.0) if r.ok]
    # The server's canary to rig-B goes through the router after all of the above: rig-B
    # would have had any of it first.
    server.put(B.command, b"canary-1")
    wait_for(lambda: b"canary-1" in canary.payloads())
    assert [k for k, _ in spy.items if not k.startswith(B.base)] == []
    assert replies == [] and asked == []


def test_the_server_may_subscribe_only_to_what_rigs_publish(bus: Bus) -> None:
    server, other, rig_a = bus.join("server"), bus.join("server"), bus.join("rig-A")
    wide, heard = Inbox(), Inbox()
    bus.keep(server.declare_subscriber("rehab/**", wide))  # denied: not what rigs publish
    bus.keep(other.declare_subscriber(A.telemetry, heard))  # allowed, in another session
    bus.keep(rig_a.declare_queryable(A.replay, lambda q: q.reply(A.replay, b"frames")))
    settle()
    delivered(lambda: rig_a.put(A.telemetry, b"samples"), heard, b"samples")
    # A round trip on the first session's own link after the router forwarded the samples:
    # its reply comes behind anything the router would have sent that session.
    replies = [r.ok.payload.to_bytes() for r in server.get(A.replay, timeout=5.0) if r.ok]
    assert replies == [b"frames"]
    assert wide.items == []


def test_only_the_server_can_declare_the_server_alive_token(bus: Bus) -> None:
    rig_a, rig_b = bus.join("rig-A"), bus.join("rig-B")
    seen = Inbox()
    bus.keep(rig_a.liveliness().declare_subscriber(SERVER_ALIVE, seen, history=True))
    server = bus.join("server")
    rigs_alive = Inbox()
    bus.keep(server.liveliness().declare_subscriber("rehab/rig/*/alive", rigs_alive))
    settle()
    bus.keep(rig_b.liveliness().declare_token(SERVER_ALIVE))
    bus.keep(rig_b.liveliness().declare_token(A.alive))  # nor another rig's token
    # The canary: rig-B's own token, declared after on the same link, reaches the server.
    bus.keep(rig_b.liveliness().declare_token(B.alive))
    wait_for(lambda: [k for k, _ in rigs_alive.items] == [B.alive])
    bus.keep(server.liveliness().declare_token(SERVER_ALIVE))  # the real one, after
    wait_for(lambda: seen.items)
    assert [k for k, _ in seen.items] == [SERVER_ALIVE]  # once: the server's
    assert [k for k, _ in rigs_alive.items] == [B.alive]  # not rig-A's from rig-B
    got = [r.ok.key_expr for r in rig_a.liveliness().get(SERVER_ALIVE, timeout=1.0) if r.ok]
    assert [str(k) for k in got] == [SERVER_ALIVE]


def test_a_certified_but_unenrolled_rig_gets_no_permission(bus: Bus, pki: Pki) -> None:
    """A rig of this CA that the ACL does not list (never enrolled, or revoked)."""
    ghost = Pki(pki.root)  # same CA, issued after the router loaded its rig list
    ghost.issue("rig-GHOST")
    try:
        server, intruder, rig_a = bus.join("server"), bus.join("rig-GHOST"), bus.join("rig-A")
        alive, data = Inbox(), Inbox()
        bus.keep(server.liveliness().declare_subscriber("rehab/rig/*/alive", alive))
        bus.keep(server.declare_subscriber("rehab/rig/*/telemetry", data))
        settle()
        # It may send nothing at all, so no canary of its own can follow its messages: it
        # is connected to the router, and what it sends goes on that link first ...
        assert list(intruder.info.routers_zid())
        bus.keep(intruder.liveliness().declare_token(RigKeys("rig-GHOST").alive))
        intruder.put(RigKeys("rig-GHOST").telemetry, b"forged")
        # ... then an enrolled rig's token and telemetry reach the same subscriptions.
        bus.keep(rig_a.liveliness().declare_token(A.alive))
        delivered(lambda: rig_a.put(A.telemetry, b"real"), data, b"real")
        wait_for(lambda: alive.items)
        assert [k for k, _ in alive.items] == [A.alive]
        assert {k for k, _ in data.items} == {A.telemetry}
    finally:
        ghost.revoke("rig-GHOST", "test")


def test_the_zenohd_configuration_bundle_runs_a_router_with_tls_and_acl(
    pki: Pki, tmp_path: Path, tls_port: int
) -> None:
    from controller.protocol.pki_cli import bundle
    from controller.protocol.transport import require_identity

    out = tmp_path / "router"
    endpoint = f"tls/127.0.0.1:{tls_port}"
    files = bundle(pki, "router", out, mount=str(out), listen=[endpoint])
    assert {p.name for p in files} == {
        "ca.pem", "router.pem", "router.key", "inventory.json", "router.json5"
    }  # fmt: skip
    assert not (out / "ca.key").exists()
    router = zenoh.open(zenoh.Config.from_file(str(out / "router.json5")))
    sessions = []
    try:
        for name in ("server", "rig-A", "rig-B"):
            ident, rigs = require_identity(pki.root, name, demo=False)
            sessions.append(
                zenoh.open(zenoh_config("client", connect=[endpoint], identity=ident, rigs=rigs))
            )
        server, rig_a, rig_b = sessions
        got = Inbox()
        sub = server.declare_subscriber("rehab/rig/*/telemetry", got)
        settle()
        delivered(lambda: rig_b.put(B.telemetry, b"own-0"), got, b"own-0")
        rig_b.put(A.telemetry, b"forged")
        rig_b.put(B.telemetry, b"own")  # the canary, behind the forged put
        rig_a.put(A.telemetry, b"real")
        wait_for(lambda: {b"own", b"real"} <= set(got.payloads()))
        assert b"forged" not in got.payloads()
        sub.undeclare()
    finally:
        for session in sessions:
            session.close()
        router.close()
