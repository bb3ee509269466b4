"""What the API's domains need of the rigs' bus, as typed protocols.

The domains (patients, sessions, rigs, display, ops) never import the bridge
(``server.bridge``, the import contracts in pyproject.toml): they receive it as a
:class:`BridgePort` through :func:`bridge_of`, and the bridge implements it. A test's stand-in
implements only the part it replaces (:class:`ConfigPort` for the patients' live change), and
mypy checks both against these protocols, so the fake and the real bridge cannot drift apart
unnoticed (``tests/server/test_ports.py``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from fastapi import Request
from numpy.typing import NDArray

from controller.protocol.messages import CommandAck, ConfigAck, Exercise, RegionParams, Status

if TYPE_CHECKING:
    from sqlalchemy.orm import Session

    from server.sessions.models import TherapySession


class RigLive(Protocol):
    """What the bridge knows of one rig right now."""

    @property
    def status(self) -> Status | None:
        """The rig's newest accepted status (``None`` before the first)."""

    @property
    def session_id(self) -> str:
        """The session the rig's newest status runs (``""``: none)."""

    @property
    def online(self) -> bool:
        """The rig's status or telemetry is fresh (server.bridge.presence)."""

    @property
    def last_status(self) -> float:
        """``time.monotonic()`` (s) when the newest status arrived (0: never)."""


class ConfigAnswer(Protocol):
    """A rig's answer to a configuration request."""

    @property
    def accepted(self) -> bool: ...

    @property
    def reason(self) -> str: ...


class ConfigPort(Protocol):
    """The live change of a running session's parameters (the patients' ``a_h``)."""

    @property
    def running(self) -> bool:
        """The bus is up: requests can reach the rigs."""

    def send_config(
        self, session: TherapySession, params: Any, reason: str, user: str
    ) -> ConfigAnswer:
        """Ask the rig of ``session`` to take ``params`` (``LawParams``); ``TimeoutError``
        when it does not answer in time."""


class BridgePort(ConfigPort, Protocol):
    """Everything the domains use of the bridge."""

    @property
    def live(self) -> Mapping[str, RigLive]:
        """Every rig heard since the server started, by id."""

    @property
    def storage_error(self) -> str:
        """Why the telemetry's writes fail (``""``: they do not)."""

    def command(
        self, rig_id: str, kind: str, session_id: str = "", timeout: float = 3.0
    ) -> CommandAck:
        """Send a command (``start``, ``stop``, ``estop``, ``reset``) and wait for its
        acknowledgement (``TimeoutError`` after ``timeout`` s)."""

    def configure(
        self,
        rig_id: str,
        *,
        params: RegionParams | None = None,
        exercise: Exercise | None = None,
        session_id: str = "",
        reason: str = "",
        user: str = "",
        ramp_s: float = 2.0,
        timeout: float = 3.0,
        within: Session | None = None,
    ) -> ConfigAck:
        """Send a configuration request and wait for the rig's acknowledgement."""

    def track_session(self, session_id: str, rig_id: str, first_seq: int | None) -> None:
        """Start recording a session whose start the rig acknowledged."""

    def abandon(self, session_id: str) -> None:
        """Stop recording a session the server closed without the rig."""

    def live_samples(
        self, rig_id: str, after_seq: int = -1, session_id: str | None = None
    ) -> NDArray[np.void]:
        """The rig's recent decimated samples, oldest first (after ``after_seq``)."""

    def stop(self) -> None:
        """Store what is pending and leave the bus."""


def bridge_of(request: Request) -> BridgePort | None:
    """The application's bridge (``None``: the server runs without Zenoh)."""
    bridge: BridgePort | None = getattr(request.app.state, "bridge", None)
    return bridge
