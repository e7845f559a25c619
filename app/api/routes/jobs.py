"""Jobs: launch, list, inspect, cancel."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from pydantic import BaseModel, Field

from app.api.deps import LeadUser, SessionDep, ViewerUser
from app.api.listing import Page
from app.jobs.registry import all_kinds
from app.models import JobPublic, JobStatus, Role
from app.services import jobs as job_service

router = APIRouter(prefix="/api/jobs", tags=["jobs"])


class JobLaunch(BaseModel):
    kind: str = Field(min_length=1, max_length=64)
    params: dict[str, Any] = Field(default_factory=dict)
    sequence_id: int | None = None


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
    sequence_id: int | None = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> Page[JobPublic]:
    rows = job_service.list_jobs(
        session, status=status_, sequence_id=sequence_id, limit=limit, offset=offset
    )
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
def launch_job(body: JobLaunch, user: ViewerUser, session: SessionDep) -> JobPublic:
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
def get_job(job_id: int, _user: ViewerUser, session: SessionDep) -> JobPublic:
    return JobPublic.model_validate(job_service.get_job(session, job_id=job_id))


@router.post("/{job_id}/cancel")
def cancel_job(job_id: int, lead: LeadUser, session: SessionDep) -> JobPublic:
    return JobPublic.model_validate(
        job_service.request_cancel(session, job_id=job_id, actor_id=lead.id)
    )
