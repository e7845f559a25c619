"""model runs, detection runs, track runs, evaluations

Revision ID: 0005
Revises: 0004

The learning half: ``model_run`` gets the training columns (kind, status, datasets, checkpoint
size, device, training time, a unique name). No earlier revision's code ever wrote a
``model_run`` row, so the table is recreated rather than altered (the upgrade refuses a
database that holds rows in it). New tables: ``detection_run`` (a detector over frames of a
sequence, its array in the store), ``track_run`` (the tracker over a detection run: tracks and
tree map in the store) and ``evaluation`` (a report against a sequence's ground truth).
Create Date: 2026-12-18 14:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
import sqlmodel
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_STR = sqlmodel.sql.sqltypes.AutoString


def _refuse_rows() -> None:
    rows = op.get_bind().execute(sa.text("SELECT COUNT(*) FROM model_run")).scalar()
    if rows:
        raise RuntimeError(
            f"model_run holds {rows} rows; revision 0005 recreates that table and expects it empty"
        )


def _old_model_run() -> None:
    op.create_table(
        "model_run",
        sa.Column("name", _STR(length=128), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=True),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("checkpoint_path", _STR(length=512), nullable=True),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["created_by_id"], ["user.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["dataset_id"], ["dataset.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["job_id"], ["job.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id"),
    )


def upgrade() -> None:
    _refuse_rows()
    op.drop_table("model_run")
    op.create_table(
        "model_run",
        sa.Column("name", _STR(length=128), nullable=False),
        sa.Column("kind", _STR(length=16), nullable=False),
        sa.Column("config", sa.JSON(), nullable=False),
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("status", sa.String(length=16), nullable=False),
        sa.Column("dataset_ids", sa.JSON(), nullable=False),
        sa.Column("dataset_paths", sa.JSON(), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("epochs_done", sa.Integer(), nullable=False),
        sa.Column("checkpoint_path", _STR(length=512), nullable=True),
        sa.Column("checkpoint_bytes", sa.Integer(), nullable=False),
        sa.Column("device", _STR(length=32), nullable=False),
        sa.Column("train_seconds", sa.Float(), nullable=False),
        sa.Column("error", _STR(length=4000), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["created_by_id"], ["user.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["job_id"], ["job.id"], ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("name"),
    )
    op.create_table(
        "detection_run",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sequence_id", sa.Integer(), nullable=False),
        sa.Column("model_run_id", sa.Integer(), nullable=True),
        sa.Column("detector", _STR(length=128), nullable=False),
        sa.Column("kind", _STR(length=16), nullable=False),
        sa.Column("frames", sa.JSON(), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("array_key", _STR(length=512), nullable=False),
        sa.Column("detection_count", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["created_by_id"], ["user.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["job_id"], ["job.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["model_run_id"], ["model_run.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["sequence_id"], ["sequence.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("detection_run", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_detection_run_sequence_id"), ["sequence_id"], unique=False
        )
    op.create_table(
        "track_run",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sequence_id", sa.Integer(), nullable=False),
        sa.Column("detection_run_id", sa.Integer(), nullable=True),
        sa.Column("detector", _STR(length=128), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("tree_count", sa.Integer(), nullable=False),
        sa.Column("tracks_key", _STR(length=512), nullable=False),
        sa.Column("tree_map_key", _STR(length=512), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["created_by_id"], ["user.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["detection_run_id"], ["detection_run.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["job_id"], ["job.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["sequence_id"], ["sequence.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("track_run", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_track_run_sequence_id"), ["sequence_id"], unique=False)
    op.create_table(
        "evaluation",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sequence_id", sa.Integer(), nullable=False),
        sa.Column("detectors", sa.JSON(), nullable=False),
        sa.Column("track", sa.Boolean(), nullable=False),
        sa.Column("truth_source", _STR(length=32), nullable=False),
        sa.Column("params", sa.JSON(), nullable=False),
        sa.Column("summary", sa.JSON(), nullable=False),
        sa.Column("report_dir", _STR(length=512), nullable=False),
        sa.Column("files", sa.JSON(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["created_by_id"], ["user.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["job_id"], ["job.id"], ondelete="SET NULL"),
        sa.ForeignKeyConstraint(["sequence_id"], ["sequence.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
    )
    with op.batch_alter_table("evaluation", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_evaluation_sequence_id"), ["sequence_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("evaluation", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_evaluation_sequence_id"))
    op.drop_table("evaluation")
    with op.batch_alter_table("track_run", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_track_run_sequence_id"))
    op.drop_table("track_run")
    with op.batch_alter_table("detection_run", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_detection_run_sequence_id"))
    op.drop_table("detection_run")
    _refuse_rows()
    op.drop_table("model_run")
    _old_model_run()
