"""Exported training sets."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import SessionDep, ViewerUser
from app.api.listing import Page
from app.models import DatasetPublic
from app.services import exports as export_service

router = APIRouter(prefix="/api/datasets", tags=["datasets"])


@router.get("")
def list_datasets(_user: ViewerUser, session: SessionDep) -> Page[DatasetPublic]:
    data = [DatasetPublic.model_validate(d) for d in export_service.list_datasets(session)]
    return Page(data=data, count=len(data))


@router.get("/{dataset_id}")
def get_dataset(dataset_id: int, _user: ViewerUser, session: SessionDep) -> DatasetPublic:
    return DatasetPublic.model_validate(export_service.get_dataset(session, dataset_id=dataset_id))
