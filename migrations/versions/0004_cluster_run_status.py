"""cluster run status

Revision ID: 0004
Revises: 0003

Adds what the clustering run classified each cluster as (``run_status``: proposed or candidate),
so that a restore returns a cluster there: since the trunk check, a cluster of many points may be a
candidate and a thin trunk's few points proposed, so point count no longer tells. Existing
automatic clusters that are still proposed or candidate get their status; reviewed ones stay NULL
(a restore then goes by point count, as before).
Create Date: 2026-12-13 13:05:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("cluster", schema=None) as batch_op:
        batch_op.add_column(sa.Column("run_status", sa.String(length=16), nullable=True))
    op.execute(
        "UPDATE cluster SET run_status = status "
        "WHERE source = 'auto' AND status IN ('proposed', 'candidate')"
    )


def downgrade() -> None:
    with op.batch_alter_table("cluster", schema=None) as batch_op:
        batch_op.drop_column("run_status")
