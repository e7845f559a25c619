"""Cluster runs, clusters and review actions."""

from __future__ import annotations

from fastapi import APIRouter
from pydantic import BaseModel

from app.api.deps import AnnotatorUser, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import BodyVersion, IdPath, IdQuery
from app.models import ClusterPublic, ClusterSetPublic, Role
from app.services import clustering as clustering_service
from app.services import review as review_service
from app.services import sequences as sequence_service
from app.services.errors import NotFound
from app.services.review import ReviewAction

router = APIRouter(prefix="/api", tags=["clusters"])


class ActionRequest(BaseModel):
    action: ReviewAction
    version: BodyVersion


@router.get("/sequences/{sequence_id}/cluster-sets")
def list_cluster_sets(
    sequence_id: IdPath, _user: ViewerUser, session: SessionDep
) -> Page[ClusterSetPublic]:
    sequence_service.get_sequence(session, sequence_id=sequence_id)
    rows = clustering_service.list_cluster_sets(session, sequence_id=sequence_id)
    data = [ClusterSetPublic.model_validate(r) for r in rows]
    return Page(data=data, count=len(data))


@router.get("/sequences/{sequence_id}/clusters")
def list_clusters(
    sequence_id: IdPath,
    _user: ViewerUser,
    session: SessionDep,
    cluster_set_id: IdQuery = None,
) -> Page[ClusterPublic]:
    """Clusters of the sequence's latest run (or of ``cluster_set_id``)."""
    sequence_service.get_sequence(session, sequence_id=sequence_id)
    if cluster_set_id is None:
        run = clustering_service.latest_cluster_set(session, sequence_id=sequence_id)
        if run is None:
            return Page(data=[], count=0)
        cluster_set_id = run.id
    else:
        run = clustering_service.get_cluster_set(session, cluster_set_id=cluster_set_id)
        if run.sequence_id != sequence_id:
            raise NotFound(f"cluster set {cluster_set_id} is not a run of sequence {sequence_id}")
    rows = clustering_service.list_clusters(session, cluster_set_id=cluster_set_id or 0)
    data = [review_service.public(c) for c in rows]
    return Page(data=data, count=len(data))


@router.get("/clusters/{cluster_id}")
def get_cluster(cluster_id: IdPath, _user: ViewerUser, session: SessionDep) -> ClusterPublic:
    return review_service.public(review_service.get_cluster(session, cluster_id=cluster_id))


@router.post("/clusters/{cluster_id}/actions")
def cluster_action(
    cluster_id: IdPath, body: ActionRequest, user: AnnotatorUser, session: SessionDep
) -> ClusterPublic:
    """Accept, delete, restore or promote; 409 with the current cluster when ``version`` is stale."""
    cluster = review_service.apply_action(
        session,
        cluster_id=cluster_id,
        action=body.action,
        version=body.version,
        actor_id=user.id,
        actor_role=Role(user.role),
    )
    return review_service.public(cluster)
