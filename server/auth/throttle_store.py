"""The sign-in backoff in the database (``login_throttle``), so that every API replica behind
a load balancer counts the same failures: an attacker spreading guesses over the replicas
gets the free attempts once, not once per replica, and a block set by one replica holds on
all of them. Times are Unix seconds (replicas share no monotonic clock).

The audit rows' rate limit (:class:`~server.auth.throttle.TokenBucket`) and the number of
password checks at once stay per replica: they protect that replica's audit volume and CPU
(docs/scaling.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from sqlalchemy import Double, Executable, Integer, String, delete
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Mapped, Session, mapped_column

from server.auth.throttle import Backoff
from server.db import Base, Database

#: One failure in this many deletes the keys forgotten already.
PRUNE_EVERY = 100
#: Characters of a key kept (an account's name is at most 64, a browser's key a digest).
KEY_MAX = 200


class LoginThrottle(Base):
    """One throttled key: an account, a browser that signed in before, a client address."""

    __tablename__ = "login_throttle"

    key: Mapped[str] = mapped_column(String(KEY_MAX), primary_key=True)
    failures: Mapped[int] = mapped_column(Integer)
    last: Mapped[float] = mapped_column(Double)
    blocked_until: Mapped[float] = mapped_column(Double)


class StoredBackoff(Backoff):
    """:class:`Backoff` whose records are rows of ``db``; the same delays and forgetting.
    A failure is counted under the row's lock (PostgreSQL: ``SELECT … FOR UPDATE`` after an
    ``INSERT … ON CONFLICT DO NOTHING``, so two replicas' first failures of a key make one
    row; SQLite: the writer's ``BEGIN IMMEDIATE``), so no failure is lost to a race."""

    def __init__(
        self,
        db: Database,
        *,
        free: int,
        base_s: float,
        max_s: float,
        forget_s: float,
        clock: Callable[[], float] = time.time,
    ) -> None:
        super().__init__(free=free, base_s=base_s, max_s=max_s, forget_s=forget_s, clock=clock)
        self.db = db
        self._count = 0

    def retry_after(self, key: str) -> float:
        now = self.clock()
        with self.db.sessions() as db:
            row = db.get(LoginThrottle, key[:KEY_MAX])
            wait = row.blocked_until - now if row and now - row.last <= self.forget_s else 0.0
            db.rollback()
        return max(0.0, wait)

    def failure(self, key: str) -> float:
        now, key = self.clock(), key[:KEY_MAX]
        with self.db.writer() as db:
            db.execute(_insert_if_missing(db, key, now))
            row = db.get_one(LoginThrottle, key, with_for_update=True, populate_existing=True)
            if now - row.last > self.forget_s:
                row.failures = 0
            row.failures += 1
            row.last = now
            block = self.delay(row.failures)
            row.blocked_until = now + block
            self._count += 1
            if self._count % PRUNE_EVERY == 0:
                db.execute(delete(LoginThrottle).where(LoginThrottle.last < now - self.forget_s))
            db.commit()
        return block

    def success(self, key: str) -> None:
        with self.db.writer() as db:
            db.execute(delete(LoginThrottle).where(LoginThrottle.key == key[:KEY_MAX]))
            db.commit()


def _insert_if_missing(db: Session, key: str, now: float) -> Executable:
    """The key's row with no failure yet, unless it is there already (the server's two
    databases, SQLite and PostgreSQL, both have ``ON CONFLICT DO NOTHING``)."""
    values = {"key": key, "failures": 0, "last": now, "blocked_until": 0.0}
    if db.get_bind().dialect.name == "postgresql":
        return postgresql.insert(LoginThrottle).values(values).on_conflict_do_nothing()
    return sqlite.insert(LoginThrottle).values(values).on_conflict_do_nothing()
