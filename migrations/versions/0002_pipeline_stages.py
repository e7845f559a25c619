"""pipeline stages: map, trunk measures, label sets

Revision ID: 0002
Revises: 0001

Adds the global map's size and parameters to sequences, trunk measures and carry-over links to
clusters, and label sets (per-frame boxes live in the array store).
Create Date: 2026-12-13 09:49:30.404122
"""

from collections.abc import Sequence

import sqlalchemy as sa
import sqlmodel
from alembic import op


revision: str = '0002'
down_revision: str | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('label_set',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('sequence_id', sa.Integer(), nullable=False),
    sa.Column('cluster_set_id', sa.Integer(), nullable=False),
    sa.Column('params', sa.JSON(), nullable=False),
    sa.Column('frame_count', sa.Integer(), nullable=False),
    sa.Column('labeled_frame_count', sa.Integer(), nullable=False),
    sa.Column('box_count', sa.Integer(), nullable=False),
    sa.Column('job_id', sa.Integer(), nullable=True),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['cluster_set_id'], ['cluster_set.id'], ondelete='CASCADE'),
    sa.ForeignKeyConstraint(['job_id'], ['job.id'], ondelete='SET NULL'),
    sa.ForeignKeyConstraint(['sequence_id'], ['sequence.id'], ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id')
    )
    with op.batch_alter_table('label_set', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_label_set_cluster_set_id'), ['cluster_set_id'], unique=False)
        batch_op.create_index(batch_op.f('ix_label_set_sequence_id'), ['sequence_id'], unique=False)

    with op.batch_alter_table('cluster', schema=None) as batch_op:
        batch_op.add_column(sa.Column('trunk_x_m', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('trunk_y_m', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('base_z_m', sa.Float(), nullable=True))
        batch_op.add_column(sa.Column('carried_from_id', sa.Integer(), nullable=True))
        batch_op.create_foreign_key(
            'fk_cluster_carried_from_id', 'cluster', ['carried_from_id'], ['id'], ondelete='SET NULL'
        )

    with op.batch_alter_table('sequence', schema=None) as batch_op:
        batch_op.add_column(sa.Column('map_point_count', sa.Integer(), nullable=False, server_default='0'))
        batch_op.add_column(sa.Column('map_params', sa.JSON(), nullable=False, server_default='{}'))




def downgrade() -> None:
    with op.batch_alter_table('sequence', schema=None) as batch_op:
        batch_op.drop_column('map_params')
        batch_op.drop_column('map_point_count')

    with op.batch_alter_table('cluster', schema=None) as batch_op:
        batch_op.drop_constraint('fk_cluster_carried_from_id', type_='foreignkey')
        batch_op.drop_column('carried_from_id')
        batch_op.drop_column('base_z_m')
        batch_op.drop_column('trunk_y_m')
        batch_op.drop_column('trunk_x_m')

    with op.batch_alter_table('label_set', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_label_set_sequence_id'))
        batch_op.drop_index(batch_op.f('ix_label_set_cluster_set_id'))

    op.drop_table('label_set')

