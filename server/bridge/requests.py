"""The requests a server process sent rigs, kept in the database where another process
reads them (``bus_requests``).

When the API and the ingest run in separate processes (``REHAB_INGEST=0`` and
``rehab ingest``), the API replica sends a rig its configuration requests and commands, and
an ingest worker hears the rig's answers: a ``config_applied`` event is taken only as the
answer to a request a server sent (with the user and the reason of the server's own
record), and a stop's acknowledgement gives the session's last sample. The API writes each
request here before it puts it on the bus; the worker reads it when the answer is not one of
its own. A configuration request is taken once. Rows older than :data:`KEEP_S` are deleted
as new ones are written.
"""

from __future__ import annotations

from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import String, delete, select, update
from sqlalchemy.orm import Mapped, Session, mapped_column

from server.db import Base, Database, utcnow

#: How long a request is kept for its answer (s): acknowledgements come within seconds.
KEEP_S = 24 * 3600.0
#: One write in this many deletes the rows older than :data:`KEEP_S`.
PRUNE_EVERY = 200


class BusRequest(Base):
    """A configuration request or a command a server process sent a rig."""

    __tablename__ = "bus_requests"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)  # request or command id
    rig_id: Mapped[str] = mapped_column(String(64))
    kind: Mapped[str] = mapped_column(String(16))  # "config" or a command's kind
    user: Mapped[str] = mapped_column(String(100), default="")
    reason: Mapped[str] = mapped_column(String(500), default="")
    changes: Mapped[dict[str, Any]] = mapped_column(default=dict)
    taken: Mapped[bool] = mapped_column(default=False)
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)


class RequestLog:
    """Writes and reads :class:`BusRequest` rows of one database."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._writes = 0

    def remember(
        self,
        rid: str,
        rig: str,
        kind: str,
        *,
        user: str = "",
        reason: str = "",
        changes: dict[str, Any] | None = None,
        within: Session | None = None,
    ) -> None:
        """Record a request before it is sent: committed when this returns, or flushed in
        ``within`` (the caller's unit of work, committed with it; the worker that hears the
        answer looks again for a few seconds)."""
        row = BusRequest(
            id=rid,
            rig_id=rig,
            kind=kind,
            user=user[:100],
            reason=reason[:500],
            changes=changes or {},
        )
        if within is not None:
            within.add(row)
            within.flush()
            return
        with self.db.writer() as db:
            db.add(row)
            self._writes += 1
            if self._writes % PRUNE_EVERY == 1:
                _prune(db)
            db.commit()

    def command_rig(self, cid: str) -> str | None:
        """The rig a command of this id was sent to, or ``None``."""
        with self.db.sessions() as db:
            row = db.get(BusRequest, cid)
            return row.rig_id if row is not None and row.kind != "config" else None

    def take_config(self, rid: str) -> BusRequest | None:
        """The configuration request of this id, once (``None`` if unknown or taken)."""
        with self.db.writer() as db:
            taken = db.execute(
                update(BusRequest)
                .where(BusRequest.id == rid, BusRequest.kind == "config", ~BusRequest.taken)
                .values(taken=True)
            )
            row = db.scalars(select(BusRequest).where(BusRequest.id == rid)).first()
            db.commit()
            return row if getattr(taken, "rowcount", 0) == 1 else None


def _prune(db: Session) -> None:
    db.execute(
        delete(BusRequest).where(BusRequest.created_at < utcnow() - timedelta(seconds=KEEP_S))
    )
