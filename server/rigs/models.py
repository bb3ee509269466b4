"""Rigs as the server has seen them on Zenoh."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import String
from sqlalchemy.orm import Mapped, mapped_column

from server.db import Base, utcnow


class Rig(Base):
    __tablename__ = "rigs"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    name: Mapped[str] = mapped_column(String(100), default="")
    first_seen: Mapped[datetime] = mapped_column(default=utcnow)
    last_seen: Mapped[datetime | None] = mapped_column(default=None)
    online: Mapped[bool] = mapped_column(default=False)
    state: Mapped[str] = mapped_column(String(16), default="")
    health: Mapped[dict[str, Any]] = mapped_column(default=dict)
