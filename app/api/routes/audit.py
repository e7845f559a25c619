"""The audit log (leads and admins)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from app.api.deps import LeadUser, SessionDep
from app.api.listing import Page
from app.api.params import IdQuery, OffsetQuery
from app.models import AuditEventPublic
from app.services import audit as audit_service

router = APIRouter(prefix="/api/audit", tags=["audit"])


@router.get("")
def list_events(
    _lead: LeadUser,
    session: SessionDep,
    object_type: str | None = None,
    object_id: IdQuery = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: OffsetQuery = 0,
) -> Page[AuditEventPublic]:
    rows = audit_service.list_events(
        session, object_type=object_type, object_id=object_id, limit=limit, offset=offset
    )
    data = [AuditEventPublic.model_validate(e) for e in rows]
    return Page(data=data, count=len(data))
