"""Review edits of cluster runs: draw, fit box, merge, split; undo and redo; progress."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from pydantic import BaseModel, Field, model_validator
from sqlmodel import Session

from app.api.deps import AnnotatorUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import MAX_ID, BodyId, BodyVersion, IdPath
from app.models import (
    AuditEventPublic,
    Box,
    ClusterPublic,
    ReviewProgress,
    Role,
    SequencePublic,
    User,
)
from app.runtime import Runtime
from app.services import review as review_service
from app.services.review import HistoryStep

router = APIRouter(prefix="/api", tags=["review"])


class DrawRequest(BaseModel):
    """Either a box (world frame, yaw allowed) or the map indices of a rectangle selection."""

    box: Box | None = None
    point_indices: list[Annotated[int, Field(ge=0, le=MAX_ID)]] | None = Field(
        default=None, min_length=1, max_length=10_000_000
    )
    labels_version: BodyVersion | None = Field(
        default=None, description="The run's labels version you saw (409 when stale)."
    )

    @model_validator(mode="after")
    def _one_of(self) -> DrawRequest:
        if (self.box is None) == (self.point_indices is None):
            raise ValueError("give exactly one of box and point_indices")
        return self


class VersionRequest(BaseModel):
    version: BodyVersion


class MergeRequest(BaseModel):
    version: BodyVersion
    other_id: BodyId
    other_version: BodyVersion


class SplitRequest(BaseModel):
    version: BodyVersion
    parts: int = Field(default=2, ge=2, le=review_service.MAX_PARTS)


class CompleteRequest(BaseModel):
    complete: bool = True
    force: bool = False


class HistoryStepPublic(BaseModel):
    event: AuditEventPublic
    target: AuditEventPublic
    clusters: list[ClusterPublic]
    labels_version: int | None


def _step(step: HistoryStep) -> HistoryStepPublic:
    return HistoryStepPublic(
        event=AuditEventPublic.model_validate(step.event),
        target=AuditEventPublic.model_validate(step.target),
        clusters=[review_service.public(c) for c in step.clusters],
        labels_version=step.labels_version,
    )


@router.post("/cluster-sets/{cluster_set_id}/draw", status_code=status.HTTP_201_CREATED)
def draw(
    cluster_set_id: IdPath,
    body: DrawRequest,
    user: AnnotatorUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> ClusterPublic:
    """Add a missed tree: the free non-ground points inside a box or a selection (accepted)."""
    data_dir, role = runtime.settings.data_dir, Role(user.role)
    if body.box is not None:
        cluster = review_service.draw_cluster(
            session, data_dir=data_dir, cluster_set_id=cluster_set_id,
            box=review_service.box3d(body.box), actor_id=user.id, actor_role=role,
            labels_version=body.labels_version,
        )  # fmt: skip
    else:
        cluster = review_service.draw_cluster_from_points(
            session, data_dir=data_dir, cluster_set_id=cluster_set_id,
            point_indices=body.point_indices or [], actor_id=user.id, actor_role=role,
            labels_version=body.labels_version,
        )  # fmt: skip
    return review_service.public(cluster)


@router.post("/clusters/{cluster_id}/fit-box")
def fit_box(
    cluster_id: IdPath,
    body: VersionRequest,
    user: AnnotatorUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> ClusterPublic:
    """Fit the box tightly to the cluster's points; 409 with ``current`` when stale."""
    cluster = review_service.fit_box(
        session, data_dir=runtime.settings.data_dir, cluster_id=cluster_id,
        version=body.version, actor_id=user.id, actor_role=Role(user.role),
    )  # fmt: skip
    return review_service.public(cluster)


@router.post("/clusters/{cluster_id}/merge")
def merge(
    cluster_id: IdPath,
    body: MergeRequest,
    user: AnnotatorUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> ClusterPublic:
    """Merge ``other_id`` into this cluster; returns this cluster with its new measures."""
    cluster = review_service.merge_clusters(
        session, data_dir=runtime.settings.data_dir, keep_id=cluster_id,
        keep_version=body.version, other_id=body.other_id, other_version=body.other_version,
        actor_id=user.id, actor_role=Role(user.role),
    )  # fmt: skip
    return review_service.public(cluster)


@router.post("/clusters/{cluster_id}/split")
def split(
    cluster_id: IdPath,
    body: SplitRequest,
    user: AnnotatorUser,
    session: SessionDep,
    runtime: RuntimeDep,
) -> Page[ClusterPublic]:
    """Split the cluster into ``parts`` by x-y k-means; the parts, largest (this cluster) first."""
    rows = review_service.split_cluster(
        session, data_dir=runtime.settings.data_dir, cluster_id=cluster_id,
        version=body.version, parts=body.parts, actor_id=user.id, actor_role=Role(user.role),
    )  # fmt: skip
    data = [review_service.public(c) for c in rows]
    return Page(data=data, count=len(data))


@router.get("/clusters/{cluster_id}/history")
def history(
    cluster_id: IdPath,
    _user: ViewerUser,
    session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> Page[AuditEventPublic]:
    """The review events that touched the cluster, newest first."""
    rows = review_service.cluster_history(session, cluster_id=cluster_id, limit=limit)
    data = [AuditEventPublic.model_validate(e) for e in rows]
    return Page(data=data, count=len(data))


@router.post("/sequences/{sequence_id}/review/undo")
def undo(
    sequence_id: IdPath, user: AnnotatorUser, session: SessionDep, runtime: RuntimeDep
) -> HistoryStepPublic:
    """Undo your latest review edit on the sequence (409 when someone else changed it since)."""
    return _history_step(review_service.undo, sequence_id, user, session, runtime)


@router.post("/sequences/{sequence_id}/review/redo")
def redo(
    sequence_id: IdPath, user: AnnotatorUser, session: SessionDep, runtime: RuntimeDep
) -> HistoryStepPublic:
    """Redo the review edit you undid last on the sequence."""
    return _history_step(review_service.redo, sequence_id, user, session, runtime)


def _history_step(
    call: Callable[..., Any], sequence_id: int, user: User, session: Session, runtime: Runtime
) -> HistoryStepPublic:
    """``review_service.undo`` or ``redo`` for ``user`` on the sequence, as the reply."""
    step = call(
        session, data_dir=runtime.settings.data_dir, user_id=user.id or 0,
        sequence_id=sequence_id, actor_role=Role(user.role),
    )  # fmt: skip
    return _step(step)


@router.get("/sequences/{sequence_id}/review/progress")
def progress(sequence_id: IdPath, _user: ViewerUser, session: SessionDep) -> ReviewProgress:
    return review_service.review_progress(session, sequence_id=sequence_id)


@router.post("/sequences/{sequence_id}/review/complete")
def complete(
    sequence_id: IdPath, body: CompleteRequest, user: AnnotatorUser, session: SessionDep
) -> SequencePublic:
    """Mark the review complete (409 while proposed clusters remain, unless ``force``) or not."""
    sequence = review_service.set_review_complete(
        session, sequence_id=sequence_id, complete=body.complete, force=body.force,
        actor_id=user.id, actor_role=Role(user.role),
    )  # fmt: skip
    return SequencePublic.model_validate(sequence)
