"""Review tasks: a lead assigns a sequence (or a region of its map, or some clusters) to an annotator."""

from __future__ import annotations

from datetime import date, datetime
from enum import StrEnum
from typing import Annotated

from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, enum_column, utcnow


class TaskScope(StrEnum):
    """What a task covers of its sequence's latest clustering run."""

    sequence = "sequence"
    """Every cluster."""
    region = "region"
    """Clusters whose box centre lies in an x/y rectangle of the map (world frame, metres)."""
    clusters = "clusters"
    """A list of cluster ids."""


class TaskStatus(StrEnum):
    open = "open"
    done = "done"


class ReviewTask(SQLModel, table=True):
    """One assignment. ``round`` counts reviews: a task sent back for a second review is round 2.

    Sending a task back (:func:`app.services.review_tasks.reopen_task`) puts its accepted and
    deleted clusters back to proposed, so the second review decides on each of them again; the
    first decisions stay in the audit log.
    """

    __tablename__ = "review_task"

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    assignee_id: int = Field(foreign_key="user.id", index=True, ondelete="CASCADE")
    assigned_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    scope: TaskScope = Field(default=TaskScope.sequence, sa_column=enum_column(TaskScope))
    region_x_min_m: float | None = None
    region_y_min_m: float | None = None
    region_x_max_m: float | None = None
    region_y_max_m: float | None = None
    cluster_ids: list[int] = Field(default_factory=list, sa_type=JSONType)
    due_date: date | None = None
    note: str = Field(default="", max_length=500)
    status: TaskStatus = Field(default=TaskStatus.open, sa_column=enum_column(TaskStatus))
    round: int = Field(default=1, ge=1)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    reopened_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    completed_at: datetime | None = Field(default=None, sa_type=UTCDateTime)


class TaskRegion(SQLModel):
    """An x/y rectangle of the map, world frame, metres (min below max on both axes)."""

    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float


_MAX_ID = 2**63 - 1
_ClusterId = Annotated[int, Field(ge=1, le=_MAX_ID)]


class ReviewTaskCreate(SQLModel):
    """A new task: ``region`` or ``cluster_ids`` narrow it (not both); neither: the whole sequence."""

    sequence_id: int = Field(ge=1, le=_MAX_ID)
    assignee: str = Field(min_length=1, max_length=64, description="The annotator's user name.")
    due_date: date | None = None
    region: TaskRegion | None = None
    cluster_ids: list[_ClusterId] | None = Field(default=None, min_length=1, max_length=10000)
    note: str = Field(default="", max_length=500)


class TaskReviewer(SQLModel):
    """Who decided on how many of a task's clusters (the latest decision per cluster)."""

    username: str | None
    clusters: int


class TaskProgress(SQLModel):
    """Counts of a task's clusters in the latest run (see
    :func:`app.services.review.progress.count_review`)."""

    total: int = Field(description="Clusters to decide on: proposed, accepted and deleted.")
    reviewed: int
    remaining: int
    candidate: int = Field(description="Small clusters not proposed as trees (not counted).")
    text: str = Field(
        description="The counts in one sentence, e.g. '6 of 14 clusters not reviewed'."
    )


class ReviewTaskPublic(SQLModel):
    id: int
    sequence_id: int
    sequence_name: str
    assignee: str
    assigned_by: str | None
    scope: TaskScope
    region: TaskRegion | None
    cluster_ids: list[int]
    due_date: date | None
    note: str
    status: TaskStatus
    round: int
    overdue: bool
    created_at: datetime
    reopened_at: datetime | None
    completed_at: datetime | None
    progress: TaskProgress
    reviewers: list[TaskReviewer]
    review_url: str
