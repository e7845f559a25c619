"""Recorded sequences and their frames. Point data lives in the array store, never here."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import UniqueConstraint
from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, enum_column, utcnow


class SequenceStatus(StrEnum):
    registered = "registered"
    ingesting = "ingesting"
    ready = "ready"
    failed = "failed"


class SequenceBase(SQLModel):
    name: str = Field(
        min_length=1,
        max_length=128,
        schema_extra={"pattern": r"^[A-Za-z0-9_.-]+$"},
        sa_column_kwargs={"unique": True},
    )
    source: str = Field(default="", max_length=1024, description="Where the recording came from.")
    description: str = Field(default="", max_length=4000)


class SequenceCreate(SequenceBase):
    pass


class SequenceUpdate(SQLModel):
    description: str | None = Field(default=None, max_length=4000)


class Sequence(SequenceBase, table=True):
    id: int | None = Field(default=None, primary_key=True)
    source_format: str = Field(default="", max_length=64)
    calibration: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    frame_count: int = Field(default=0, ge=0)
    status: SequenceStatus = Field(
        default=SequenceStatus.registered, sa_column=enum_column(SequenceStatus)
    )
    storage_dir: str = Field(default="", max_length=512, description="Relative to the data dir.")
    review_complete: bool = False
    map_point_count: int = Field(default=0, ge=0, description="Points of the global map; 0: none.")
    map_params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    updated_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class SequencePublic(SequenceBase):
    id: int
    source_format: str
    calibration: dict[str, Any]
    frame_count: int
    status: SequenceStatus
    review_complete: bool
    map_point_count: int
    map_params: dict[str, Any]
    created_at: datetime
    updated_at: datetime


class Frame(SQLModel, table=True):
    """One posed frame. ``pose`` is camera-to-world as 16 row-major floats."""

    __table_args__ = (UniqueConstraint("sequence_id", "index", name="uq_frame_sequence_index"),)

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    index: int = Field(ge=0)
    timestamp_s: float
    pose: list[float] = Field(sa_type=JSONType)
    point_count: int = Field(default=0, ge=0)
    has_image: bool = False


class FramePublic(SQLModel):
    id: int
    sequence_id: int
    index: int
    timestamp_s: float
    pose: list[float]
    point_count: int
    has_image: bool
