"""Exported training sets (trained detectors: ``app.models.model_run``)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, utcnow


class DatasetBase(SQLModel):
    name: str = Field(
        min_length=1,
        max_length=128,
        schema_extra={"pattern": r"^[A-Za-z0-9_.-]+$"},
        sa_column_kwargs={"unique": True},
    )
    description: str = Field(default="", max_length=4000)


class Dataset(DatasetBase, table=True):
    """A KITTI-style export. ``path`` is relative to the data directory."""

    id: int | None = Field(default=None, primary_key=True)
    path: str = Field(max_length=512)
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    manifest: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    sequence_ids: list[int] = Field(default_factory=list, sa_type=JSONType)
    frame_count: int = Field(default=0, ge=0)
    label_count: int = Field(default=0, ge=0)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class DatasetPublic(DatasetBase):
    id: int
    path: str
    params: dict[str, Any]
    sequence_ids: list[int]
    frame_count: int
    label_count: int
    created_at: datetime
