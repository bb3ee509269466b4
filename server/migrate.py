"""Bring a database to the current schema (Alembic ``upgrade head``).

Until the first Alembic revision exists this creates the tables from the models.
"""

from __future__ import annotations

from server.db import make_engine


def upgrade(url: str) -> None:
    import server.models as models

    engine = make_engine(url)
    models.Base.metadata.create_all(engine)
    engine.dispose()
