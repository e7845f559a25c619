"""Review tasks: leads assign, annotators see (and finish) their own."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, status

from app.api.deps import CurrentUser, LeadUser, SessionDep
from app.api.listing import Page
from app.api.params import IdPath
from app.models import ReviewTaskCreate, ReviewTaskPublic, TaskStatus
from app.services import review_tasks as task_service

router = APIRouter(prefix="/api/tasks", tags=["review tasks"])


@router.get("")
def list_tasks(
    user: CurrentUser,
    session: SessionDep,
    username: Annotated[
        str | None, Query(alias="user", max_length=64, description="Only this user's tasks.")
    ] = None,
    task_status: Annotated[TaskStatus | None, Query(alias="status")] = None,
) -> Page[ReviewTaskPublic]:
    """Leads see every task (or one user's); everyone else only their own (403 for another's)."""
    tasks = task_service.list_tasks(
        session, actor_id=user.id, actor_role=user.role, username=username, status=task_status
    )
    data = [task_service.task_public(session, task=t) for t in tasks]
    return Page(data=data, count=len(data))


@router.post("", status_code=status.HTTP_201_CREATED)
def create_task(body: ReviewTaskCreate, lead: LeadUser, session: SessionDep) -> ReviewTaskPublic:
    task = task_service.create_task(session, data=body, actor_id=lead.id, actor_role=lead.role)
    return task_service.task_public(session, task=task)


@router.get("/{task_id}")
def get_task(task_id: IdPath, user: CurrentUser, session: SessionDep) -> ReviewTaskPublic:
    task = task_service.get_task(session, task_id=task_id, actor_id=user.id, actor_role=user.role)
    return task_service.task_public(session, task=task)


@router.post("/{task_id}/complete")
def complete_task(task_id: IdPath, user: CurrentUser, session: SessionDep) -> ReviewTaskPublic:
    """Its assignee (or a lead) marks it done; 409 while clusters remain."""
    task = task_service.complete_task(
        session, task_id=task_id, actor_id=user.id, actor_role=user.role
    )
    return task_service.task_public(session, task=task)


@router.post("/{task_id}/reopen")
def reopen_task(task_id: IdPath, lead: LeadUser, session: SessionDep) -> ReviewTaskPublic:
    """Send it back for another review: its decided clusters are proposed again (round + 1)."""
    task = task_service.reopen_task(
        session, task_id=task_id, actor_id=lead.id, actor_role=lead.role
    )
    return task_service.task_public(session, task=task)


@router.delete("/{task_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_task(task_id: IdPath, lead: LeadUser, session: SessionDep) -> None:
    task_service.delete_task(session, task_id=task_id, actor_id=lead.id, actor_role=lead.role)
