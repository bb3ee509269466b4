"""The pairings in the database (``display_pairings``), so that every API replica behind a
load balancer knows them: a screen paired through one replica claims its code and streams
through another, and an unpairing through any of them ends it everywhere. A restart keeps
them (each still ends at its expiry).

Each change is made in the caller's unit of work (``within``, the request's session, which
commits it with its audit row; on SQLite it holds the write lock already: ``BEGIN
IMMEDIATE``, so a writer transaction of our own would wait for it and fail), or else in a
short writer transaction of its own. A claim is one ``UPDATE … RETURNING`` of an unclaimed
row, so a code is claimed once even when two replicas receive it at the same moment.

The code is kept as an HMAC under the server's secret key (it is typed once and never shown
again). An open stream asks the database whether its pairing is still live at most every
:data:`RECHECK_S` (off the event loop); the replica that unpaired knows at once. The
wrong-code throttle stays per replica: N replicas allow N times
:data:`~server.display.capability.CLAIM_FAILURES_PER_MIN` guesses a minute, against
31⁸ ≈ 8.5 · 10¹¹ codes that live 10 minutes (docs/scaling.md).
"""

from __future__ import annotations

import hashlib
import hmac
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from sqlalchemy import Boolean, Double, Row, String, delete, select, update
from sqlalchemy.orm import Mapped, Session, mapped_column
from starlette.concurrency import run_in_threadpool

from server.db import Base, Database
from server.display.capability import LIFETIME_S, Pairing, Pairings, issue, normal_code

#: s between two checks in the database that a streaming screen's pairing is still live.
RECHECK_S = 1.0
#: Pairings whose last check is remembered (forgotten all at once past this).
CHECKED_MAX = 10_000
_CODE_DOMAIN = b"rehab-display-code:v1:"


class DisplayPairing(Base):
    """One screen paired with a rig (times are Unix seconds, as in the capability)."""

    __tablename__ = "display_pairings"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    rig_id: Mapped[str] = mapped_column(String(64), index=True)
    by: Mapped[str] = mapped_column(String(100))
    expires: Mapped[float] = mapped_column(Double)
    code_hash: Mapped[str] = mapped_column(String(64), index=True)
    code_expires: Mapped[float] = mapped_column(Double)
    claimed: Mapped[bool] = mapped_column(Boolean, default=False)


#: What a replica last read of a pairing: when (``clock``), its rig and expiry ("" and 0
#: when it is gone).
_Seen = tuple[float, str, float]


@dataclass
class StoredPairings(Pairings):
    """:class:`Pairings` kept in ``db``; the same answers and refusals. ``clock`` (monotonic,
    s) times the rechecks of open streams."""

    db: Database = field(kw_only=True)
    clock: Callable[[], float] = field(default=time.monotonic, kw_only=True)
    _checked: dict[str, _Seen] = field(default_factory=dict)

    def _hash(self, code: str) -> str:
        message = _CODE_DOMAIN + code.encode()
        return hmac.new(self.secret.encode(), message, hashlib.sha256).hexdigest()

    @contextmanager
    def _unit(self, within: Session | None) -> Iterator[Session]:
        """``within`` (flushed here, committed by its owner) or a writer transaction of its
        own, committed here."""
        if within is not None:
            yield within
            within.flush()
            return
        with self.db.writer() as db:
            yield db
            db.commit()

    def pair(
        self,
        rig: str,
        by: str,
        lifetime_s: float = LIFETIME_S,
        now: float | None = None,
        within: Session | None = None,
    ) -> tuple[Pairing, str]:
        t = time.time() if now is None else now
        pairing = self._new(rig, by, lifetime_s, t)
        with self._unit(within) as db:
            db.execute(delete(DisplayPairing).where(DisplayPairing.expires <= t))
            db.add(
                DisplayPairing(
                    id=pairing.id,
                    rig_id=rig,
                    by=by,
                    expires=pairing.expires,
                    code_hash=self._hash(pairing.code),
                    code_expires=pairing.code_expires,
                    claimed=False,
                )
            )
        return pairing, issue(self.secret, rig, pairing.id, pairing.expires)

    def claim(
        self, code: str, now: float | None = None, within: Session | None = None
    ) -> tuple[Pairing, str]:
        t = time.time() if now is None else now
        self._refuse_if_guessing(t)
        taken = update(DisplayPairing).where(
            DisplayPairing.code_hash == self._hash(normal_code(code)),
            DisplayPairing.claimed.is_(False),
            DisplayPairing.code_expires > t,
        )
        with self._unit(within) as db:
            row = db.execute(
                taken.values(claimed=True).returning(*_COLUMNS),
                execution_options={"synchronize_session": False},
            ).first()
        if row is None:
            raise self._wrong_code(t)
        p = _pairing(row)
        return p, issue(self.secret, p.rig, p.id, p.expires)

    def _fresh(self, pairing_id: str) -> _Seen | None:
        seen = self._checked.get(pairing_id)
        return seen if seen is not None and self.clock() - seen[0] < RECHECK_S else None

    def live(self, pairing_id: str, rig: str, now: float | None = None) -> bool:
        t = time.time() if now is None else now
        seen = self._fresh(pairing_id)
        if seen is None:
            at = self.clock()
            with self.db.sessions() as db:
                row = db.get(DisplayPairing, pairing_id)
                seen = (at, row.rig_id, row.expires) if row is not None else (at, "", 0.0)
                db.rollback()
            if len(self._checked) >= CHECKED_MAX:
                self._checked.clear()
            self._checked[pairing_id] = seen
        return seen[1] == rig and t < seen[2]

    async def alive(self, pairing_id: str, rig: str, now: float | None = None) -> bool:
        t = time.time() if now is None else now
        seen = self._fresh(pairing_id)
        if seen is None:  # due: read off the event loop
            return await run_in_threadpool(self.live, pairing_id, rig, t)
        return seen[1] == rig and t < seen[2]

    def of_rig(self, rig: str, now: float | None = None) -> list[Pairing]:
        t = time.time() if now is None else now
        with self.db.sessions() as db:
            rows = db.execute(
                select(*_COLUMNS).where(DisplayPairing.rig_id == rig, DisplayPairing.expires > t)
            ).all()
            db.rollback()
        return [_pairing(r) for r in rows]

    def unpair(self, rig: str, within: Session | None = None) -> list[Pairing]:
        t = time.time()
        gone = delete(DisplayPairing).where(DisplayPairing.rig_id == rig).returning(*_COLUMNS)
        with self._unit(within) as db:
            rows = db.execute(gone, execution_options={"synchronize_session": False}).all()
        at = self.clock()
        for r in rows:  # this replica's streams end within one tick; the others' in RECHECK_S
            self._checked[r.id] = (at, "", 0.0)
        return [_pairing(r) for r in rows if r.expires > t]


_COLUMNS = (
    DisplayPairing.id,
    DisplayPairing.rig_id,
    DisplayPairing.by,
    DisplayPairing.expires,
    DisplayPairing.code_expires,
    DisplayPairing.claimed,
)


def _pairing(row: Row[str, str, str, float, float, bool]) -> Pairing:
    """A stored pairing (of :data:`_COLUMNS`) as :class:`Pairing`; its code is not kept."""
    return Pairing(row.id, row.rig_id, row.by, row.expires, "", row.code_expires, row.claimed)
