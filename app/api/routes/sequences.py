"""Sequences and their frames."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from pydantic import BaseModel, Field

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import IdPath, OffsetQuery
from app.models import FramePublic, JobPublic, Role, SequenceCreate, SequencePublic, SequenceUpdate
from app.services import ingest as ingest_service
from app.services import sequences as sequence_service
from app.services.inventory import InventorySpec

router = APIRouter(prefix="/api/sequences", tags=["sequences"])

Limit = Annotated[int, Query(ge=1, le=5000)]
Offset = OffsetQuery


@router.get("")
def list_sequences(
    _user: ViewerUser, session: SessionDep, limit: Limit = 500, offset: Offset = 0
) -> Page[SequencePublic]:
    rows = sequence_service.list_sequences(session, limit=limit, offset=offset)
    data = [SequencePublic.model_validate(s) for s in rows]
    return Page(data=data, count=len(data))


@router.post("", status_code=status.HTTP_201_CREATED)
def create_sequence(
    body: SequenceCreate, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> SequencePublic:
    sequence = sequence_service.create_sequence(
        session, data=body, data_dir=runtime.settings.data_dir, actor_id=lead.id
    )
    return SequencePublic.model_validate(sequence)


class IngestRequest(BaseModel):
    path: str = Field(min_length=1, max_length=4096, description="Inside an import folder.")
    name: str = Field(min_length=1, max_length=128)
    format: str = Field(default="auto", max_length=32)
    options: dict[str, Any] = Field(default_factory=dict, description="Format options.")
    description: str = Field(default="", max_length=4000)
    inventory: InventorySpec | None = Field(
        default=None,
        description="An optional field inventory (inside an import folder) stored as ground "
        "truth; one that cannot be used is a warning of the job, not a refusal.",
    )


@router.post("/ingest", status_code=status.HTTP_202_ACCEPTED)
def ingest_sequence(
    body: IngestRequest, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> JobPublic:
    """Check the recording's structure now (4xx on error), then ingest it in a job."""
    job = ingest_service.enqueue_ingest(
        session,
        path=body.path,
        name=body.name,
        fmt=body.format,
        options=body.options,
        description=body.description,
        inventory=body.inventory,
        allowed_roots=runtime.settings.allowed_import_roots,
        limits=runtime.settings.ingest_limits,
        actor_id=lead.id,
        actor_role=Role(lead.role),
    )
    return JobPublic.model_validate(job)


@router.get("/{sequence_id}")
def get_sequence(sequence_id: IdPath, _user: ViewerUser, session: SessionDep) -> SequencePublic:
    return SequencePublic.model_validate(
        sequence_service.get_sequence(session, sequence_id=sequence_id)
    )


@router.patch("/{sequence_id}")
def update_sequence(
    sequence_id: IdPath, body: SequenceUpdate, lead: LeadUser, session: SessionDep
) -> SequencePublic:
    sequence = sequence_service.update_sequence(
        session, sequence_id=sequence_id, data=body, actor_id=lead.id
    )
    return SequencePublic.model_validate(sequence)


@router.delete("/{sequence_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_sequence(
    sequence_id: IdPath, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> None:
    sequence_service.delete_sequence(
        session, sequence_id=sequence_id, data_dir=runtime.settings.data_dir, actor_id=lead.id
    )


@router.get("/{sequence_id}/frames")
def list_frames(
    sequence_id: IdPath,
    _user: ViewerUser,
    session: SessionDep,
    limit: Limit = 1000,
    offset: Offset = 0,
) -> Page[FramePublic]:
    rows = sequence_service.list_frames(
        session, sequence_id=sequence_id, limit=limit, offset=offset
    )
    data = [FramePublic.model_validate(f) for f in rows]
    return Page(data=data, count=len(data))
