"""Exported training sets."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status
from fastapi.responses import StreamingResponse

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import IdPath
from app.models import DatasetPublic
from app.services import dataset_admin, dataset_archive
from app.services import exports as export_service

router = APIRouter(prefix="/api/datasets", tags=["datasets"])


@router.get("")
def list_datasets(_user: ViewerUser, session: SessionDep) -> Page[DatasetPublic]:
    data = [DatasetPublic.model_validate(d) for d in export_service.list_datasets(session)]
    return Page(data=data, count=len(data))


@router.get("/{dataset_id}")
def get_dataset(dataset_id: IdPath, _user: ViewerUser, session: SessionDep) -> DatasetPublic:
    return DatasetPublic.model_validate(export_service.get_dataset(session, dataset_id=dataset_id))


@router.get("/{dataset_id}/details")
def get_dataset_details(
    dataset_id: IdPath, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """Size on disk, file count and manifest of an export; ``present`` is false when its folder
    is gone (``problem`` says why)."""
    dataset = export_service.get_dataset(session, dataset_id=dataset_id)
    return dataset_admin.dataset_details(
        dataset, data_dir=runtime.settings.data_dir,
        export_roots=runtime.settings.allowed_export_roots,
    )  # fmt: skip


@router.delete("/{dataset_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_dataset(
    dataset_id: IdPath, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> None:
    """Delete an export (leads): its record, then its folder. 409 while a training job reads it."""
    dataset_admin.delete_dataset(
        session, dataset_id=dataset_id, data_dir=runtime.settings.data_dir,
        export_roots=runtime.settings.allowed_export_roots, actor_id=lead.id,
    )  # fmt: skip


@router.get(
    "/{dataset_id}/download",
    response_class=StreamingResponse,
    responses={200: {"content": {dataset_archive.MEDIA_TYPE: {}}}},
)
def download_dataset(
    dataset_id: IdPath, _lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> StreamingResponse:
    """The export folder as ``<name>.tar`` (uncompressed POSIX tar), streamed in chunks.

    Leads and admins only. 404 when the dataset or its folder is gone; 409 when the folder holds
    a symbolic link (nothing outside the export folder is ever read).
    """
    dataset = export_service.get_dataset(session, dataset_id=dataset_id)
    archive = dataset_archive.plan_archive(
        dataset,
        data_dir=runtime.settings.data_dir,
        export_roots=runtime.settings.allowed_export_roots,
    )
    return StreamingResponse(
        archive.chunks(),
        media_type=dataset_archive.MEDIA_TYPE,
        headers={
            "Content-Disposition": f'attachment; filename="{archive.filename}"',
            "Content-Length": str(archive.size_bytes),
        },
    )
