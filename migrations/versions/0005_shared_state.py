"""shared state: the sign-in backoff and the patient's screens' pairings in the database

Two API replicas behind a load balancer must behave like one: the failed sign-ins of a key
(``login_throttle``: an account, a browser that signed in before, an address) and the
pairings of the patients' screens (``display_pairings``, the code kept as an HMAC) were in
each process's memory.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-22 09:50:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0005"
down_revision: str | Sequence[str] | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "login_throttle",
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("failures", sa.Integer(), nullable=False),
        sa.Column("last", sa.Double(), nullable=False),
        sa.Column("blocked_until", sa.Double(), nullable=False),
        sa.PrimaryKeyConstraint("key", name=op.f("pk_login_throttle")),
    )
    op.create_table(
        "display_pairings",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("rig_id", sa.String(length=64), nullable=False),
        sa.Column("by", sa.String(length=100), nullable=False),
        sa.Column("expires", sa.Double(), nullable=False),
        sa.Column("code_hash", sa.String(length=64), nullable=False),
        sa.Column("code_expires", sa.Double(), nullable=False),
        sa.Column("claimed", sa.Boolean(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_display_pairings")),
    )
    op.create_index(
        op.f("ix_display_pairings_rig_id"), "display_pairings", ["rig_id"], unique=False
    )
    op.create_index(
        op.f("ix_display_pairings_code_hash"), "display_pairings", ["code_hash"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_display_pairings_code_hash"), table_name="display_pairings")
    op.drop_index(op.f("ix_display_pairings_rig_id"), table_name="display_pairings")
    op.drop_table("display_pairings")
    op.drop_table("login_throttle")
