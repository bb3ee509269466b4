"""what-if: each user's latest what-if per session in the database

"Adopt" refers to the latest what-if a user ran on a session; it was kept in the API
process's memory, so a what-if run through one replica could not be adopted through another.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-22 11:00:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0006"
down_revision: str | Sequence[str] | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "what_if_latest",
        sa.Column("username", sa.String(length=100), nullable=False),
        sa.Column("session_id", sa.String(length=36), nullable=False),
        sa.Column("a_h", sa.Double(), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["sessions.id"],
            name=op.f("fk_what_if_latest_session_id_sessions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("username", "session_id", name=op.f("pk_what_if_latest")),
    )


def downgrade() -> None:
    op.drop_table("what_if_latest")
