"""scale out: one chunk per first sample, the requests sent to rigs

``telemetry_chunks`` gets a unique index on ``(session_id, first_seq)`` instead of the plain
one: a chunk written twice (an ingest worker and its replacement, a replay of what was stored)
is inserted once (the writer's ``ON CONFLICT DO NOTHING``). Chunks already doubled are kept
once (the first written) before the index is made.

``bus_requests``: the configuration requests and commands an API process sent rigs, read by
the ingest worker that hears the rigs' answers (``server.bridge.requests``).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-22 09:10:00+00:00
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

# revision identifiers, used by Alembic.
revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.execute(
        "DELETE FROM telemetry_chunks WHERE id NOT IN "
        "(SELECT MIN(id) FROM telemetry_chunks GROUP BY session_id, first_seq)"
    )
    op.drop_index("ix_telemetry_chunks_session_seq", table_name="telemetry_chunks")
    op.create_index(
        "uq_telemetry_chunks_session_seq",
        "telemetry_chunks",
        ["session_id", "first_seq"],
        unique=True,
    )
    op.create_table(
        "bus_requests",
        sa.Column("id", sa.String(length=32), nullable=False),
        sa.Column("rig_id", sa.String(length=64), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("user", sa.String(length=100), nullable=False),
        sa.Column("reason", sa.String(length=500), nullable=False),
        sa.Column("changes", sa.JSON(), nullable=False),
        sa.Column("taken", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_bus_requests")),
    )
    op.create_index(
        op.f("ix_bus_requests_created_at"), "bus_requests", ["created_at"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_bus_requests_created_at"), table_name="bus_requests")
    op.drop_table("bus_requests")
    op.drop_index("uq_telemetry_chunks_session_seq", table_name="telemetry_chunks")
    op.create_index(
        "ix_telemetry_chunks_session_seq", "telemetry_chunks", ["session_id", "first_seq"]
    )
