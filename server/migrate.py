"""Bring a database to a schema revision with Alembic, in process (no subprocess).

The migrations live in ``migrations/`` next to ``alembic.ini`` at the top of the project;
``migrations/env.py`` reads the URL passed here through ``config.attributes``. These are what
``rehab db upgrade | downgrade | current`` run, and what the tests use to build databases.
"""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect

from server.db import make_engine

#: ``alembic.ini`` at the top of the project (the folder holding ``server/``), else the copy
#: (with ``migrations/``) an installed wheel carries in ``server/_alembic`` (hatch_build.py).
ALEMBIC_INI = Path(__file__).resolve().parent.parent / "alembic.ini"
if not ALEMBIC_INI.is_file():
    ALEMBIC_INI = Path(__file__).resolve().parent / "_alembic" / "alembic.ini"
VERSION_TABLE = "alembic_version"


class MigrationError(RuntimeError):
    """The database cannot be migrated as asked; the message says why."""


def alembic_config(url: str) -> Config:
    """The Alembic configuration of the project, aimed at ``url``, leaving logging alone."""
    if not ALEMBIC_INI.is_file():
        raise MigrationError(f"alembic.ini not found at {ALEMBIC_INI} (run from a checkout)")
    config = Config(str(ALEMBIC_INI))
    config.attributes["url"] = url
    config.attributes["configure_logger"] = False
    return config


def head() -> str | None:
    """The newest revision of the migration scripts."""
    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def current(url: str) -> str | None:
    """The revision the database at ``url`` is at; ``None`` when it has none (empty)."""
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            heads = MigrationContext.configure(connection).get_current_heads()
    finally:
        engine.dispose()
    return ",".join(sorted(heads)) if heads else None


def _adopt_unversioned(url: str, config: Config) -> None:
    """A database made by ``create_all`` before the migrations existed has the tables but no
    version: stamp it at head if its schema is exactly the models', refuse otherwise."""
    import server.models as models

    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            tables = set(inspect(connection).get_table_names())
            if not tables or VERSION_TABLE in tables:
                return
            context = MigrationContext.configure(
                connection, opts={"compare_type": True, "render_as_batch": True}
            )
            diff = compare_metadata(context, models.Base.metadata)
    finally:
        engine.dispose()
    if diff:
        raise MigrationError(
            f"the database has tables ({', '.join(sorted(tables))}) but no Alembic version and "
            f"its schema differs from the models in {len(diff)} place(s); migrate it by hand "
            "or start from an empty database"
        )
    command.stamp(config, "head")


def upgrade(url: str, revision: str = "head") -> None:
    """``alembic upgrade <revision>`` (default: the newest) on ``url``."""
    config = alembic_config(url)
    _adopt_unversioned(url, config)
    command.upgrade(config, revision)


def downgrade(url: str, revision: str = "base") -> None:
    """``alembic downgrade <revision>`` (default: ``base``, an empty database) on ``url``."""
    command.downgrade(alembic_config(url), revision)
