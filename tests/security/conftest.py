"""Shared pieces for the bus security tests: a clinic CA with a server, a router and two
rigs (session-scoped, it is slow to make keys), and Zenoh sessions on loopback TLS."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from controller.protocol.pki import Pki
from controller.protocol.transport import require_identity, zenoh_config
from tests.runtime.conftest import free_port
from tests.server.conftest import (  # noqa: F401  (fixtures of the server tests, reused)
    _drop_postgres_template,
    database_url,
    fast_password_hashing,
)

RIGS = ("rig-A", "rig-B")


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """A CA with ``server``, ``router``, ``rig-A`` and ``rig-B`` enrolled."""
    pki = Pki(tmp_path_factory.mktemp("pki"))
    pki.init(clinic="test clinic")
    for name in ("server", "router", *RIGS):
        pki.issue(name)
    return pki


@pytest.fixture
def tls_port() -> int:
    return free_port()


class Bus:
    """A router on loopback TLS with the generated ACL, and clients joining it."""

    def __init__(self, pki: Pki, port: int) -> None:
        self.pki = pki
        self.endpoint = f"tls/127.0.0.1:{port}"
        self.sessions: list[zenoh.Session] = []
        self.declared: list[Any] = []
        self.router = self._open(
            zenoh_config(
                "router",
                [self.endpoint],
                identity=pki.identity("router").check(),
                rigs=pki.rigs(),
            )
        )

    def _open(self, conf: zenoh.Config) -> zenoh.Session:
        session = zenoh.open(conf)
        self.sessions.append(session)
        return session

    def join(self, name: str) -> zenoh.Session:
        """A client session with the identity ``name`` and the ACL it would load itself."""
        ident, rigs = require_identity(self.pki.root, name, demo=False)
        return self._open(
            zenoh_config("client", connect=[self.endpoint], identity=ident, rigs=rigs)
        )

    def keep(self, item: Any) -> Any:
        self.declared.append(item)
        return item

    def close(self) -> None:
        for item in self.declared:
            with contextlib.suppress(Exception):  # its session is gone already
                item.undeclare()
        for session in reversed(self.sessions):
            session.close()


@pytest.fixture
def bus(pki: Pki, tls_port: int) -> Iterator[Bus]:
    b = Bus(pki, tls_port)
    yield b
    b.close()


def plain_config(mode: str, connect: list[str], **tls: str) -> zenoh.Config:
    """A Zenoh configuration an outsider would write (no ACL, optional TLS settings)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in tls.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    return conf
