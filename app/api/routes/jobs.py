"""Jobs: launch, list, inspect, cancel."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from pydantic import BaseModel, Field, ValidationError, field_validator

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import BodyId, IdPath, IdQuery, OffsetQuery, check_json_integers
from app.jobs.registry import all_kinds
from app.models import JobPublic, JobStatus, Role
from app.services import exports as export_service
from app.services import job_logs
from app.services import jobs as job_service
from app.settings import Settings

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


class JobLaunch(BaseModel):
    kind: str = Field(min_length=1, max_length=64)
    params: dict[str, Any] = Field(default_factory=dict)
    sequence_id: BodyId | None = None

    @field_validator("params")
    @classmethod
    def _integers_fit(cls, value: dict[str, Any]) -> dict[str, Any]:
        return check_json_integers(value)


class JobKindPublic(BaseModel):
    name: str
    description: str
    required_role: Role
    params_schema: dict[str, Any]


@router.get("")
def list_jobs(
    _user: ViewerUser,
    session: SessionDep,
    status_: Annotated[JobStatus | None, Query(alias="status")] = None,
    sequence_id: IdQuery = None,
    kind: Annotated[str | None, Query(min_length=1, max_length=64)] = None,
    created_by_id: IdQuery = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: OffsetQuery = 0,
) -> Page[JobPublic]:
    """Jobs, newest first; filter by ``status``, ``sequence_id``, ``kind`` and ``created_by_id``
    (the user who launched them)."""
    rows = job_service.list_jobs(
        session, status=status_, sequence_id=sequence_id, kind=kind,
        created_by_id=created_by_id, limit=limit, offset=offset,
    )  # fmt: skip
    data = [JobPublic.model_validate(j) for j in rows]
    return Page(data=data, count=len(data))


@router.get("/kinds")
def list_kinds(_user: ViewerUser) -> Page[JobKindPublic]:
    data = [
        JobKindPublic(
            name=k.name,
            description=k.description,
            required_role=k.required_role,
            params_schema=k.params_model.model_json_schema(),
        )
        for k in all_kinds()
    ]
    return Page(data=data, count=len(data))


@router.post("", status_code=status.HTTP_201_CREATED)
def launch_job(
    body: JobLaunch, user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> JobPublic:
    if Role(user.role).at_least(Role.lead):  # below: enqueue answers 403 first
        _precheck(body, runtime.settings)
    job = job_service.enqueue(
        session,
        kind=body.kind,
        params=body.params,
        actor_id=user.id,
        actor_role=Role(user.role),
        sequence_id=body.sequence_id,
    )
    return JobPublic.model_validate(job)


@router.get("/{job_id}")
def get_job(job_id: IdPath, _user: ViewerUser, session: SessionDep) -> JobPublic:
    return JobPublic.model_validate(job_service.get_job(session, job_id=job_id))


class JobLog(BaseModel):
    job_id: int
    lines: list[str] = Field(description="The last lines of the job's log, oldest first.")
    truncated: bool = Field(description="Older lines were left out.")


@router.get("/{job_id}/log")
def get_job_log(
    job_id: IdPath,
    _user: ViewerUser,
    session: SessionDep,
    runtime: RuntimeDep,
    lines: Annotated[int, Query(ge=1, le=5000)] = 200,
) -> JobLog:
    """The tail of the job's log: its start, progress messages, warnings and how it ended."""
    job_service.get_job(session, job_id=job_id)  # 404 for an unknown job
    tail, truncated = job_logs.tail(runtime.settings.data_dir, job_id, lines=lines)
    return JobLog(job_id=job_id, lines=tail, truncated=truncated)


@router.post("/{job_id}/cancel")
def cancel_job(job_id: IdPath, lead: LeadUser, session: SessionDep) -> JobPublic:
    return JobPublic.model_validate(
        job_service.request_cancel(session, job_id=job_id, actor_id=lead.id)
    )


def _precheck(body: JobLaunch, settings: Settings) -> None:
    """Checks that need the settings, made before a job is queued (422 instead of a failed job)."""
    if body.kind == "dataset.export":
        try:
            params = export_service.ExportParams.model_validate(body.params)
        except ValidationError:
            return  # enqueue reports invalid parameters
        export_service.resolve_export_dir(
            name=params.name, out_dir=params.out_dir, export_roots=settings.allowed_export_roots
        )
