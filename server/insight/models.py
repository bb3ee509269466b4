"""What the insight routes keep between two requests, in the database so that every API
replica sees it: each user's latest what-if per session, which "adopt" refers to."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import Double, ForeignKey, String, Text
from sqlalchemy.orm import Mapped, mapped_column

from server.db import Base, utcnow


class LatestWhatIf(Base):
    """A user's latest what-if replay of a session: the ``a_h`` it tried (m) and the reason
    an adoption records (the prediction in words)."""

    __tablename__ = "what_if_latest"

    username: Mapped[str] = mapped_column(String(100), primary_key=True)
    session_id: Mapped[str] = mapped_column(
        ForeignKey("sessions.id", ondelete="CASCADE"), primary_key=True
    )
    a_h: Mapped[float] = mapped_column(Double)
    reason: Mapped[str] = mapped_column(Text)
    at: Mapped[datetime] = mapped_column(default=utcnow)
