"""Reference data every database needs: the recovery stages from the law's presets."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from controller.law.presets import STAGE_PRESETS
from server.db import Database
from server.stages.models import Stage

#: Region parameters a stage preset carries (the rest stay the rig's).
STAGE_FIELDS = ("a_h", "a", "k1", "p", "h_t", "beta", "w_s", "a_r_reading")


def ensure_reference_data(db: Database) -> None:
    """Insert the stage presets that are missing (idempotent). In a writer transaction (on
    SQLite it takes the write lock before it reads, so an ingest process writing at the same
    time makes it wait, not fail); a replica starting at the same moment that inserted them
    first is no error."""
    try:
        _insert_missing_stages(db)
    except IntegrityError:  # another API replica inserted them in between
        _insert_missing_stages(db)


def _insert_missing_stages(db: Database) -> None:
    with db.writer() as session:
        have = set(session.scalars(select(Stage.code)))
        for position, preset in enumerate(STAGE_PRESETS):
            if preset.code in have:
                continue
            params = {k: v for k, v in preset.params.to_dict().items() if k in STAGE_FIELDS}
            session.add(
                Stage(
                    code=preset.code,
                    name=preset.name,
                    description=preset.description,
                    position=position,
                    params=params,
                )
            )
        session.commit()
