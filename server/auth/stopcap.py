"""The stop-only capability: a page keeps a working emergency stop after its sign-in ends.

A signed-in page that shows running rigs asks for one (``POST /api/auth/stop-capability``)
and keeps it in memory only (never a cookie, never storage). It names its user, the sign-in
it was issued to, the rigs it covers and when it expires; it is an HMAC-SHA256 of those
under the server's secret key, so nothing about it is stored and rotating the key revokes
every one. Sent as the ``X-Stop-Capability`` header, it is accepted by the emergency-stop
routes only (``POST /api/rigs/{id}/estop``, ``POST /api/sessions/{id}/estop``), for the rigs
it names, until it expires: every other route ignores the header and answers 401 without a
sign-in. A custom header cannot be sent by another site's form, so it needs no CSRF token.
The emergency stop it allows is audited as its original user's, ``via`` the capability.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Request

from server.auth.models import Role, User
from server.auth.service import require_role
from server.auth.signed import UnsignedError, sign, unsign
from server.deps import DB, AppSettings, current_user
from server.errors import DomainError

__all__ = ["HEADER", "LIFETIME_S", "Actor", "Capability", "EstopActor", "issue", "verify"]

#: The request header that carries a capability.
HEADER = "X-Stop-Capability"
#: How long a capability stays valid (s): a page refreshes its own while signed in (at half
#: this), so after its sign-in ends its emergency stop keeps working for at most this long.
LIFETIME_S = 15 * 60.0
#: What the capability allows (the only kind there is); signed with it.
KIND = "estop"
_DOMAIN = "rehab-stop-capability:v1:"


@dataclass(frozen=True)
class Capability:
    """What a valid capability names: its user (id, name), the sign-in it was issued to,
    the rigs it covers and its expiry (Unix time, s)."""

    user_id: int
    username: str
    sign_in: int
    rigs: tuple[str, ...]
    expires: float

    def covers(self, rig_id: str) -> bool:
        return rig_id in self.rigs


def issue(
    secret: str,
    *,
    user_id: int,
    username: str,
    sign_in: int,
    rigs: list[str],
    lifetime_s: float = LIFETIME_S,
    now: float | None = None,
) -> tuple[str, Capability]:
    """A new capability for ``rigs`` (the token and what it names)."""
    expires = round((time.time() if now is None else now) + lifetime_s, 3)
    cap = Capability(user_id, username, sign_in, tuple(sorted(set(rigs))), expires)
    claims = {"k": KIND, "u": user_id, "n": username, "s": sign_in, "r": list(cap.rigs),
              "e": expires}  # fmt: skip
    return sign(secret, _DOMAIN, claims), cap


def _refuse(why: str, status: int = 401) -> DomainError:
    return DomainError(status, f"stop-only capability refused: {why}")


def verify(secret: str, token: str, now: float | None = None) -> Capability:
    """What ``token`` names, or a 401 saying why it is refused (malformed, not signed by
    this server, of another kind, expired). Whether it covers a rig is the caller's check
    (:meth:`Capability.covers`)."""
    try:
        signed: Any = unsign(secret, _DOMAIN, token, 4096)
    except UnsignedError as exc:
        raise _refuse(str(exc)) from None
    try:
        claims = signed
        cap = Capability(
            user_id=int(claims["u"]),
            username=str(claims["n"]),
            sign_in=int(claims["s"]),
            rigs=tuple(str(r) for r in claims["r"]),
            expires=float(claims["e"]),
        )
        kind = claims["k"]
    except (ValueError, KeyError, TypeError):
        raise _refuse("malformed") from None
    if kind != KIND:
        raise _refuse(f"it allows {kind!r}, not an emergency stop")
    if cap.expires <= (time.time() if now is None else now):
        raise _refuse("expired; sign in again")
    return cap


# --- the emergency-stop routes' dependency --------------------------------------------------


@dataclass(frozen=True)
class Actor:
    """Who presses an emergency stop: a signed-in staff member (``capability`` ``None``),
    or the original user of a stop-only capability."""

    user: User
    capability: Capability | None = None

    def check(self, rig_id: str) -> None:
        """A 403 when a capability does not cover ``rig_id`` (a sign-in covers every rig)."""
        if self.capability is not None and not self.capability.covers(rig_id):
            raise _refuse(f"it does not cover rig {rig_id!r}", status=403)

    def audit(self) -> dict[str, Any]:
        """What the audit row adds: how the stop was allowed."""
        if self.capability is None:
            return {}
        return {"via": "stop-only capability", "sign_in": self.capability.sign_in}


def estop_actor(request: Request, db: DB, settings: AppSettings) -> Actor:
    """The signed-in staff member (as every route: cookie + CSRF, or a bearer token), or,
    when the request carries :data:`HEADER`, the capability's user (whose sign-in may have
    ended; a user deleted since is refused). A capability is checked as it is: a bad one is
    a 401 even with a sign-in beside it."""
    token = request.headers.get(HEADER)
    if token is None:
        user = current_user(request, db, settings)
        require_role(user, Role.THERAPIST, Role.ENGINEER)
        return Actor(user)
    cap = verify(settings.secret_key.get_secret_value(), token)
    found = db.get(User, cap.user_id)
    if found is None or found.username != cap.username:
        raise _refuse("its user no longer exists")
    return Actor(found, cap)


#: The emergency-stop routes' user: a sign-in or a stop-only capability.
EstopActor = Annotated[Actor, Depends(estop_actor)]
