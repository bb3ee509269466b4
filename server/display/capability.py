"""The display-only capability and its pairing codes.

A therapist pairs a screen with a rig (``POST /api/display/{rig_id}/pair``): the server
makes a *pairing* (a random id, the rig, who paired it, its expiry) and answers with a
capability token and a short pairing code. The token is an HMAC-SHA256, under the server's
secret key, of ``{kind: "display", rig, pairing, expiry}``; it is accepted by one route
only, ``GET /api/display/{rig_id}/stream`` of its own rig, and only while its pairing is
live: unpairing (``DELETE /api/display/{rig_id}/pair``) ends every pairing of the rig at
once. The server keeps its pairings in the database (``server.display.stored``), so every
API replica knows them; :class:`Pairings` here keeps them in memory. The code (8 characters,
10 minutes, used once) is typed on the screen's own browser and exchanged for the token
(``POST /api/display/claim``), so a TV can be paired without a link. Every other route
ignores the token: it names no user, so anything that needs a sign-in answers 401.
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from server.auth.signed import UnsignedError, sign, unsign
from server.errors import DomainError

__all__ = [
    "CODE_LIFETIME_S",
    "HEADER",
    "LIFETIME_S",
    "Pairing",
    "Pairings",
    "issue",
    "verify",
]

#: The request header that carries the capability.
HEADER = "X-Display-Capability"
#: How long a pairing (and its token) lasts (s): a clinic's day.
LIFETIME_S = 12 * 3600.0
#: How long a pairing code can be claimed (s).
CODE_LIFETIME_S = 10 * 60.0
#: Wrong codes accepted in a minute, from anywhere, before claims answer 429.
CLAIM_FAILURES_PER_MIN = 20
KIND = "display"
_DOMAIN = "rehab-display-capability:v1:"
#: Pairing-code letters: no 0/O, 1/I/L (read off a tablet and typed).
_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 8


@dataclass(frozen=True)
class Claims:
    """What a well-signed token names: its rig, its pairing and its expiry (Unix time, s)."""

    rig: str
    pairing: str
    expires: float


def issue(secret: str, rig: str, pairing: str, expires: float) -> str:
    """The token of one pairing."""
    claims = {"k": KIND, "r": rig, "p": pairing, "e": round(expires, 3)}
    return sign(secret, _DOMAIN, claims)


def _refuse(why: str, status: int = 401) -> DomainError:
    return DomainError(status, f"display capability refused: {why}")


def verify(secret: str, token: str, rig: str, now: float | None = None) -> Claims:
    """The token's claims when it is this server's, of the display kind, for ``rig`` and not
    expired; else a 401 (403 for another rig's) saying why. Whether its pairing is still
    live is :meth:`Pairings.live`'s."""
    if not token:
        raise _refuse(f"no {HEADER} header")
    try:
        signed: Any = unsign(secret, _DOMAIN, token, 2048)
    except UnsignedError as exc:
        raise _refuse(str(exc)) from None
    try:
        raw = signed
        claims = Claims(rig=str(raw["r"]), pairing=str(raw["p"]), expires=float(raw["e"]))
        kind = raw["k"]
    except (ValueError, KeyError, TypeError):
        raise _refuse("malformed") from None
    if kind != KIND:
        raise _refuse(f"it is of kind {kind!r}")
    if claims.rig != rig:
        raise _refuse(f"it is for rig {claims.rig!r}, not {rig!r}", status=403)
    if claims.expires <= (time.time() if now is None else now):
        raise _refuse("expired: pair the screen again from the live page")
    return claims


@dataclass
class Pairing:
    """One screen paired with a rig."""

    id: str
    rig: str
    by: str  # username of the therapist who paired it
    expires: float  # Unix time, s
    code: str
    code_expires: float  # Unix time, s
    claimed: bool = False


@dataclass
class Pairings:
    """The live pairings of one process, in memory (a restart unpairs every screen); the
    server keeps them in its database instead (``server.display.stored.StoredPairings``,
    whose ``within`` is the request's unit of work: a change there commits with its audit
    row, and on SQLite under the write lock that unit already holds)."""

    secret: str
    _by_id: dict[str, Pairing] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _failures: list[float] = field(default_factory=list)

    def pair(
        self,
        rig: str,
        by: str,
        lifetime_s: float = LIFETIME_S,
        now: float | None = None,
        within: Session | None = None,
    ) -> tuple[Pairing, str]:
        """A new pairing of ``rig`` and its token."""
        t = time.time() if now is None else now
        self._expire(t)
        pairing = self._new(rig, by, lifetime_s, t)
        with self._lock:
            self._by_id[pairing.id] = pairing
        return pairing, issue(self.secret, rig, pairing.id, pairing.expires)

    @staticmethod
    def _new(rig: str, by: str, lifetime_s: float, t: float) -> Pairing:
        code = "".join(secrets.choice(_ALPHABET) for _ in range(CODE_LENGTH))
        return Pairing(
            id=secrets.token_urlsafe(12),
            rig=rig,
            by=by,
            expires=t + lifetime_s,
            code=code,
            code_expires=t + min(CODE_LIFETIME_S, lifetime_s),
        )

    def claim(
        self, code: str, now: float | None = None, within: Session | None = None
    ) -> tuple[Pairing, str]:
        """The pairing and token of a pairing ``code`` (once), or 404/429 in words."""
        t = time.time() if now is None else now
        wanted = normal_code(code)
        self._refuse_if_guessing(t)
        with self._lock:
            for p in self._by_id.values():
                if (
                    not p.claimed
                    and t < p.code_expires
                    and hmac.compare_digest(p.code.encode(), wanted.encode())
                ):
                    p.claimed = True
                    return p, issue(self.secret, p.rig, p.id, p.expires)
        raise self._wrong_code(t)

    def _refuse_if_guessing(self, t: float) -> None:
        """429 once :data:`CLAIM_FAILURES_PER_MIN` wrong codes came in the last minute."""
        with self._lock:
            self._failures = [f for f in self._failures if t - f < 60.0]
            if len(self._failures) >= CLAIM_FAILURES_PER_MIN:
                raise DomainError(429, "too many wrong pairing codes: wait a minute")

    def _wrong_code(self, t: float) -> DomainError:
        """Count a wrong code; the 404 to answer."""
        with self._lock:
            self._failures.append(t)
        return DomainError(
            404, "no screen waits for this code (mistyped, used or older than 10 minutes)"
        )

    def live(self, pairing_id: str, rig: str, now: float | None = None) -> bool:
        """Whether a pairing is still live (not unpaired, not expired) for ``rig``."""
        t = time.time() if now is None else now
        p = self._by_id.get(pairing_id)
        return p is not None and p.rig == rig and t < p.expires

    async def alive(self, pairing_id: str, rig: str, now: float | None = None) -> bool:
        """:meth:`live`, from the event loop (never blocked on a database read)."""
        return self.live(pairing_id, rig, now)

    def of_rig(self, rig: str, now: float | None = None) -> list[Pairing]:
        self._expire(time.time() if now is None else now)
        with self._lock:
            return [p for p in self._by_id.values() if p.rig == rig]

    def unpair(self, rig: str, within: Session | None = None) -> list[Pairing]:
        """End every pairing of ``rig``; the pairings ended."""
        with self._lock:
            gone = [p for p in self._by_id.values() if p.rig == rig]
            for p in gone:
                del self._by_id[p.id]
        return gone

    def _expire(self, now: float) -> None:
        with self._lock:
            for key in [k for k, p in self._by_id.items() if p.expires <= now]:
                del self._by_id[key]


def normal_code(code: str) -> str:
    """A typed pairing code as issued: upper case, without spaces and the dash."""
    return code.strip().upper().replace("-", "").replace(" ", "")
