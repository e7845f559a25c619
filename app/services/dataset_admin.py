"""An export's details for the Datasets page (size, files, manifest) and deleting an export."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

from sqlmodel import Session, col, select

from app.models import Dataset, Job, JobStatus
from app.services import audit
from app.services.dataset_archive import export_folder, list_members
from app.services.errors import Conflict, NotFound
from app.services.exports import get_dataset


def dataset_details(
    dataset: Dataset, *, data_dir: Path, export_roots: list[Path]
) -> dict[str, Any]:
    """``{"id", "present", "problem", "size_bytes", "file_count", "manifest"}`` of one export.

    ``present`` is False (and ``problem`` says why) when its folder is gone or refused (a symbolic
    link, outside the allowed folders); sizes are then 0.
    """
    try:
        folder = export_folder(dataset, data_dir=data_dir, export_roots=export_roots)
        members = [m for m in list_members(folder) if not m.is_dir]
    except (NotFound, Conflict) as exc:
        return {
            "id": dataset.id, "present": False, "problem": exc.detail, "size_bytes": 0,
            "file_count": 0, "manifest": dataset.manifest,
        }  # fmt: skip
    return {
        "id": dataset.id,
        "present": True,
        "problem": None,
        "size_bytes": int(sum(m.size_bytes for m in members)),
        "file_count": len(members),
        "manifest": dataset.manifest,
    }


def _training_jobs_using(session: Session, dataset: Dataset) -> list[int]:
    active = session.exec(
        select(Job).where(
            Job.kind == "model.train",
            col(Job.status).in_([JobStatus.queued, JobStatus.running]),
        )
    ).all()
    used = []
    for job in active:
        names = job.params.get("exports") if isinstance(job.params, dict) else None
        if isinstance(names, list) and dataset.name in names and job.id is not None:
            used.append(job.id)
    return used


def delete_dataset(
    session: Session,
    *,
    dataset_id: int,
    data_dir: Path,
    export_roots: list[Path],
    actor_id: int | None,
) -> None:
    """Delete an export: its row (committed first), then its folder when it is still there.

    Raises
    ------
    NotFound
        No such dataset.
    Conflict
        A queued or running training job reads it, or its folder is a symbolic link / outside
        the allowed folders (then nothing is deleted).
    """
    dataset = get_dataset(session, dataset_id=dataset_id)
    jobs = _training_jobs_using(session, dataset)
    if jobs:
        ids = ", ".join(str(j) for j in jobs)
        raise Conflict(
            f"dataset {dataset.name!r} is read by queued or running training job(s) {ids}; "
            "cancel them or wait for them to finish"
        )
    try:
        folder: Path | None = export_folder(dataset, data_dir=data_dir, export_roots=export_roots)
    except NotFound:
        folder = None  # already gone from disk: only the row is left to delete
    audit.record(
        session,
        user_id=actor_id,
        action="dataset.delete",
        object_type="dataset",
        object_id=dataset_id,
        before={"name": dataset.name, "path": dataset.path, "frame_count": dataset.frame_count},
    )
    session.delete(dataset)
    session.commit()
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)
