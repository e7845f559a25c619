"""The learning half's records: trained detectors, detection runs, tracking runs, evaluations.

Arrays (detections, tracks, tree maps) live in the sequence's array store under the keys of
:mod:`pipeline.store.layout`; checkpoints under ``<data_dir>/models/<name>/``; evaluation reports
(JSON, CSV, PNG) under ``<data_dir>/evaluations/<id>/``. Paths here are relative to the data dir.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, enum_column, utcnow

NAME_PATTERN = r"^[A-Za-z0-9_.-]+$"


class ModelRunStatus(StrEnum):
    queued = "queued"
    training = "training"
    ready = "ready"
    failed = "failed"
    cancelled = "cancelled"


class ModelRunBase(SQLModel):
    name: str = Field(
        min_length=1,
        max_length=128,
        schema_extra={"pattern": NAME_PATTERN},
        sa_column_kwargs={"unique": True},
    )
    kind: str = Field(default="bev", max_length=16, description="Detector family: bev|pointrcnn.")
    config: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)


class ModelRun(ModelRunBase, table=True):
    """A trained (or training) detector. ``checkpoint_path`` is relative to the data directory.

    ``metrics`` holds ``{"history": [per-epoch metrics...], "best": {...}, "stopped": reason}``,
    updated after every epoch while the model trains, so the dashboard can draw its curves live.
    """

    __tablename__ = "model_run"

    id: int | None = Field(default=None, primary_key=True)
    status: ModelRunStatus = Field(
        default=ModelRunStatus.queued, sa_column=enum_column(ModelRunStatus)
    )
    dataset_ids: list[int] = Field(default_factory=list, sa_type=JSONType)
    dataset_paths: list[str] = Field(default_factory=list, sa_type=JSONType)
    metrics: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    epochs_done: int = Field(default=0, ge=0)
    checkpoint_path: str | None = Field(default=None, max_length=512)
    checkpoint_bytes: int = Field(default=0, ge=0)
    device: str = Field(default="", max_length=32, description="Device it trained on.")
    train_seconds: float = Field(default=0.0, ge=0)
    error: str = Field(default="", max_length=4000)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class ModelRunPublic(ModelRunBase):
    id: int
    status: ModelRunStatus
    dataset_ids: list[int]
    dataset_paths: list[str]
    metrics: dict[str, Any]
    epochs_done: int
    checkpoint_path: str | None
    checkpoint_bytes: int
    device: str
    train_seconds: float
    error: str
    job_id: int | None
    created_at: datetime
    updated_at: datetime


class DetectionRun(SQLModel, table=True):
    """One detector run over frames of a sequence; rows of ``DETECTION_COLUMNS`` in the store."""

    __tablename__ = "detection_run"

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    model_run_id: int | None = Field(default=None, foreign_key="model_run.id", ondelete="SET NULL")
    detector: str = Field(max_length=128, description="Model name, or 'baseline'.")
    kind: str = Field(max_length=16, description="baseline|bev|pointrcnn.")
    frames: list[int] = Field(default_factory=list, sa_type=JSONType)
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    array_key: str = Field(max_length=512, description="Array-store key of the detections.")
    detection_count: int = Field(default=0, ge=0)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class DetectionRunPublic(SQLModel):
    id: int
    sequence_id: int
    model_run_id: int | None
    detector: str
    kind: str
    frames: list[int]
    params: dict[str, Any]
    detection_count: int
    created_at: datetime


class TrackRun(SQLModel, table=True):
    """The tracker over one detection run: per-frame tracks and the tree map, in the store."""

    __tablename__ = "track_run"

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    detection_run_id: int | None = Field(
        default=None, foreign_key="detection_run.id", ondelete="SET NULL"
    )
    detector: str = Field(max_length=128)
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    tree_count: int = Field(default=0, ge=0, description="Confirmed tracks in the tree map.")
    tracks_key: str = Field(max_length=512)
    tree_map_key: str = Field(max_length=512)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class TrackRunPublic(SQLModel):
    id: int
    sequence_id: int
    detection_run_id: int | None
    detector: str
    params: dict[str, Any]
    tree_count: int
    created_at: datetime


class Evaluation(SQLModel, table=True):
    """A report comparing detectors (and their tree maps) with a sequence's ground truth."""

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    detectors: list[str] = Field(default_factory=list, sa_type=JSONType)
    track: bool = False
    truth_source: str = Field(default="", max_length=32, description="simulator|reviewed_labels.")
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    summary: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    report_dir: str = Field(default="", max_length=512, description="Relative to the data dir.")
    files: list[str] = Field(default_factory=list, sa_type=JSONType)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class EvaluationPublic(SQLModel):
    id: int
    sequence_id: int
    detectors: list[str]
    track: bool
    truth_source: str
    params: dict[str, Any]
    summary: dict[str, Any]
    files: list[str]
    created_at: datetime
