"""review edits and undo

Revision ID: 0003
Revises: 0002

Adds the labels-array version of cluster runs (optimistic counter of point-label edits), a note on
clusters (why an edit changed them), and undo bookkeeping on audit events (when an event was undone;
which event an undo or redo event refers to).
Create Date: 2026-12-13 10:33:49.955071
"""

from collections.abc import Sequence

import sqlalchemy as sa
import sqlmodel
from alembic import op


revision: str = '0003'
down_revision: str | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('audit_event', schema=None) as batch_op:
        batch_op.add_column(sa.Column('undone_at', sa.DateTime(timezone=True), nullable=True))
        batch_op.add_column(sa.Column('undo_of_id', sa.Integer(), nullable=True))
        batch_op.create_foreign_key(
            'fk_audit_event_undo_of_id', 'audit_event', ['undo_of_id'], ['id'], ondelete='SET NULL'
        )

    with op.batch_alter_table('cluster', schema=None) as batch_op:
        batch_op.add_column(
            sa.Column(
                'note',
                sqlmodel.sql.sqltypes.AutoString(length=500),
                nullable=False,
                server_default='',
            )
        )

    with op.batch_alter_table('cluster_set', schema=None) as batch_op:
        batch_op.add_column(
            sa.Column('labels_version', sa.Integer(), nullable=False, server_default='0')
        )


def downgrade() -> None:
    with op.batch_alter_table('cluster_set', schema=None) as batch_op:
        batch_op.drop_column('labels_version')

    with op.batch_alter_table('cluster', schema=None) as batch_op:
        batch_op.drop_column('note')

    with op.batch_alter_table('audit_event', schema=None) as batch_op:
        batch_op.drop_constraint('fk_audit_event_undo_of_id', type_='foreignkey')
        batch_op.drop_column('undo_of_id')
        batch_op.drop_column('undone_at')
