"""Clustering runs of a sequence's map and their clusters (tree candidates)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from pydantic import BaseModel
from sqlalchemy import UniqueConstraint
from sqlmodel import Field, SQLModel

from app.models.common import JSONType, UTCDateTime, enum_column, utcnow
from pipeline.geometry.boxes import Box3D

BOX_COLUMNS = ("box_cx", "box_cy", "box_cz", "box_dx", "box_dy", "box_dz", "box_yaw")
"""A cluster row's box columns, in :class:`~pipeline.geometry.boxes.Box3D` field order."""


def box_columns(box: Box3D) -> dict[str, Any]:
    """The box columns of a cluster row holding ``box`` (world frame, metres, radians; floats).

    ``Cluster(**box_columns(box), ...)`` creates a row with the box (the values are typed ``Any``
    so that the other keyword arguments keep their own types); :meth:`Cluster.set_box` changes
    one; :attr:`Cluster.box3d` reads it back. The one row <-> box mapping.
    """
    values = (box.x, box.y, box.z, box.dx, box.dy, box.dz, box.yaw)
    return dict(zip(BOX_COLUMNS, values, strict=True))


class ClusterStatus(StrEnum):
    proposed = "proposed"
    accepted = "accepted"
    deleted = "deleted"
    candidate = "candidate"


class ClusterSource(StrEnum):
    auto = "auto"
    manual = "manual"
    model = "model"


class Box(BaseModel):
    """The one box convention: centre (m), size (m), yaw (rad) about z, world frame."""

    cx: float
    cy: float
    cz: float
    dx: float
    dy: float
    dz: float
    yaw: float = 0.0


class ClusterSet(SQLModel, table=True):
    """One clustering run of a sequence's global map, with the parameters it used."""

    __tablename__ = "cluster_set"

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    algorithm: str = Field(default="dbscan", max_length=64)
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    cluster_count: int = Field(default=0, ge=0)
    labels_version: int = Field(
        default=0,
        ge=0,
        description="Version of the run's labels array (bumped by every edit of point labels).",
    )
    parent_id: int | None = Field(default=None, foreign_key="cluster_set.id", ondelete="SET NULL")
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class ClusterSetPublic(SQLModel):
    id: int
    sequence_id: int
    algorithm: str
    params: dict[str, Any]
    cluster_count: int
    labels_version: int
    parent_id: int | None
    created_at: datetime


class ClusterBase(SQLModel):
    status: ClusterStatus = Field(
        default=ClusterStatus.proposed, sa_column=enum_column(ClusterStatus, index=True)
    )
    source: ClusterSource = Field(default=ClusterSource.auto, sa_column=enum_column(ClusterSource))
    box_cx: float
    box_cy: float
    box_cz: float
    box_dx: float = Field(ge=0)
    box_dy: float = Field(ge=0)
    box_dz: float = Field(ge=0)
    box_yaw: float = 0.0
    point_count: int = Field(default=0, ge=0)
    diameter_m: float | None = Field(default=None, ge=0)
    height_m: float | None = Field(default=None, ge=0)
    trunk_x_m: float | None = None
    trunk_y_m: float | None = None
    base_z_m: float | None = None


class Cluster(ClusterBase, table=True):
    __table_args__ = (UniqueConstraint("cluster_set_id", "label", name="uq_cluster_set_label"),)

    id: int | None = Field(default=None, primary_key=True)
    cluster_set_id: int = Field(foreign_key="cluster_set.id", index=True, ondelete="CASCADE")
    label: int = Field(description="Label of the cluster's points in the set's labels array.")
    version: int = Field(default=1, ge=1, description="Optimistic-concurrency counter.")
    carried_from_id: int | None = Field(
        default=None,
        foreign_key="cluster.id",
        ondelete="SET NULL",
        description="The reviewed cluster of an earlier run whose decision this one inherits.",
    )
    run_status: ClusterStatus | None = Field(
        default=None,
        sa_column=enum_column(ClusterStatus, nullable=True),
        description="What the clustering run classified the cluster as (proposed or candidate), "
        "where a restore returns it; None for clusters drawn or split by hand and for clusters "
        "stored before revision 0004 (a restore then goes by point count).",
    )
    reviewed_by_id: int | None = Field(default=None, foreign_key="user.id", ondelete="SET NULL")
    reviewed_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    note: str = Field(default="", max_length=500, description="Why an edit changed it, if it did.")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)

    @property
    def box3d(self) -> Box3D:
        """The cluster's box (world frame), from its box columns."""
        return Box3D(
            self.box_cx,
            self.box_cy,
            self.box_cz,
            self.box_dx,
            self.box_dy,
            self.box_dz,
            self.box_yaw,
        )

    def set_box(self, box: Box3D) -> None:
        """Store ``box`` (world frame) in the box columns; the caller commits."""
        for name, value in box_columns(box).items():
            setattr(self, name, value)

    @property
    def box(self) -> Box:
        return Box(
            cx=self.box_cx,
            cy=self.box_cy,
            cz=self.box_cz,
            dx=self.box_dx,
            dy=self.box_dy,
            dz=self.box_dz,
            yaw=self.box_yaw,
        )


class ClusterPublic(SQLModel):
    id: int
    cluster_set_id: int
    label: int
    status: ClusterStatus
    source: ClusterSource
    box: Box
    point_count: int
    diameter_m: float | None
    height_m: float | None
    trunk_x_m: float | None
    trunk_y_m: float | None
    base_z_m: float | None
    version: int
    carried_from_id: int | None
    reviewed_by_id: int | None
    reviewed_at: datetime | None
    note: str


class ReviewProgress(SQLModel):
    """Review counts of a sequence's latest run (clusters without points of their own left out)."""

    sequence_id: int
    cluster_set_id: int | None
    review_complete: bool
    proposed: int = 0
    accepted: int = 0
    deleted: int = 0
    candidate: int = 0
    reviewed: int = Field(default=0, description="Accepted plus deleted.")
    remaining: int = Field(default=0, description="Proposed clusters still to review.")
    total: int = Field(
        default=0, description="Clusters to decide on: proposed plus accepted plus deleted."
    )
    summary: str = Field(
        default="no clustering run yet",
        description="The counts in one sentence (the review panel, the dashboard and the demo say "
        "this): '6 of 14 clusters not reviewed (plus 6 candidates: ...)'.",
    )


class LabelSet(SQLModel, table=True):
    """Per-frame labels derived from a cluster set; the boxes live in the array store."""

    __tablename__ = "label_set"

    id: int | None = Field(default=None, primary_key=True)
    sequence_id: int = Field(foreign_key="sequence.id", index=True, ondelete="CASCADE")
    cluster_set_id: int = Field(foreign_key="cluster_set.id", index=True, ondelete="CASCADE")
    params: dict[str, Any] = Field(default_factory=dict, sa_type=JSONType)
    frame_count: int = Field(default=0, ge=0)
    labeled_frame_count: int = Field(default=0, ge=0)
    box_count: int = Field(default=0, ge=0)
    job_id: int | None = Field(default=None, foreign_key="job.id", ondelete="SET NULL")
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class LabelSetPublic(SQLModel):
    id: int
    sequence_id: int
    cluster_set_id: int
    params: dict[str, Any]
    frame_count: int
    labeled_frame_count: int
    box_count: int
    created_at: datetime
