"""Evaluation reports: list, one report with its tables, its files (PNG plots, CSV, JSON)."""

from __future__ import annotations

from fastapi import APIRouter, status
from fastapi.responses import FileResponse

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import IdPath, IdQuery
from app.models import EvaluationPublic, JobPublic, Role
from app.services import evaluation as evaluation_service
from app.services import jobs as job_service

router = APIRouter(prefix="/api/evaluations", tags=["evaluations"])

MEDIA_TYPES = {".png": "image/png", ".csv": "text/csv", ".json": "application/json"}


@router.get("")
def list_evaluations(
    _user: ViewerUser, session: SessionDep, sequence_id: IdQuery = None
) -> Page[EvaluationPublic]:
    rows = evaluation_service.list_evaluations(session, sequence_id=sequence_id)
    data = [EvaluationPublic.model_validate(e) for e in rows]
    return Page(data=data, count=len(data))


@router.post("", status_code=status.HTTP_202_ACCEPTED)
def launch_evaluation(
    body: evaluation_service.EvaluateJobParams, lead: LeadUser, session: SessionDep
) -> JobPublic:
    """Queue ``map.evaluate``."""
    job = job_service.enqueue(
        session,
        kind="map.evaluate",
        params=body.model_dump(mode="json"),
        actor_id=lead.id,
        actor_role=Role(lead.role),
        sequence_id=body.sequence_id,
    )
    return JobPublic.model_validate(job)


@router.get("/{evaluation_id}")
def get_evaluation(
    evaluation_id: IdPath, _user: ViewerUser, session: SessionDep
) -> EvaluationPublic:
    return EvaluationPublic.model_validate(
        evaluation_service.get_evaluation(session, evaluation_id=evaluation_id)
    )


@router.get("/{evaluation_id}/files/{name}")
def evaluation_file(
    evaluation_id: IdPath, name: str, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> FileResponse:
    """One file of the report, by its name in ``files`` (e.g. ``counts_per_bin.png``)."""
    evaluation = evaluation_service.get_evaluation(session, evaluation_id=evaluation_id)
    path = evaluation_service.evaluation_file(
        evaluation, data_dir=runtime.settings.data_dir, name=name
    )
    return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix, "application/octet-stream"))
