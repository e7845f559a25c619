"""Export reviewed, labeled, sparsified sequences as a KITTI-style training set (a Dataset row)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app import __version__
from app.models import Cluster, Dataset, LabelSet, Sequence
from app.services import audit
from app.services.errors import Conflict, InvalidInput, NotFound
from app.services.labeling import require_label_set
from app.services.sequences import get_sequence_by_name
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.executor import Executor
from pipeline.export.kitti_export import ExportSequence, export_kitti
from pipeline.export.manifest import ExportConfig
from pipeline.io.layout import label_set_key
from pipeline.io.sequence_records import Calibration
from pipeline.labels import labels_from_array

IMAGE_DIRS = ("left", "image_2")


class ExportParams(BaseModel):
    """Typed parameters of ``dataset.export``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.-]+$")
    sequences: list[str] = Field(min_length=1, description="Sequence names, in output order.")
    split: Literal["by_sequence", "all_train"] = "by_sequence"
    val_sequences: list[str] = Field(default_factory=list)
    val_fraction: float = Field(default=0.2, ge=0, lt=1)
    out_dir: str | None = Field(default=None, description="Default: <data dir>/exports/<name>.")


def _calibration(sequence: Sequence) -> Calibration:
    c = sequence.calibration
    try:
        return Calibration(
            float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]),
            int(c["image_width"]), int(c["image_height"]), float(c["baseline"]),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInput(f"sequence {sequence.name!r} has no usable camera calibration") from exc


def _check_fresh(session: Session, sequence: Sequence, label_set: LabelSet) -> None:
    """Labels must be newer than the last review decision of their run."""
    last_review = session.exec(
        select(Cluster.reviewed_at)
        .where(Cluster.cluster_set_id == label_set.cluster_set_id)
        .where(col(Cluster.reviewed_at).is_not(None))
        .order_by(col(Cluster.reviewed_at).desc())
        .limit(1)
    ).first()
    if last_review is not None and last_review > label_set.created_at:
        raise InvalidInput(
            f"clusters of {sequence.name!r} were reviewed after its labels were made; "
            "run `arborist labels` again"
        )


def _images(sequence: Sequence, n: int) -> tuple[Path | None, ...] | None:
    source = Path(sequence.source) if sequence.source else None
    for name in IMAGE_DIRS:
        folder = source / name if source else None
        if folder is not None and folder.is_dir():
            files = sorted(folder.glob("*.png"))
            if len(files) == n:
                return tuple(files)
    return None


def export_dataset(
    session: Session,
    *,
    data_dir: Path,
    params: ExportParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
) -> Dataset:
    """Write the export and record it. Commits."""
    if session.exec(select(Dataset).where(Dataset.name == params.name)).first() is not None:
        raise Conflict(f"a dataset named {params.name!r} already exists")
    if len(set(params.sequences)) != len(params.sequences):
        raise InvalidInput("a sequence is listed twice")
    exports: list[ExportSequence] = []
    sequences = [get_sequence_by_name(session, name=name) for name in params.sequences]
    for sequence in sequences:
        label_set = require_label_set(session, sequence=sequence)
        _check_fresh(session, sequence, label_set)
        store = sequence_store(data_dir, sequence)
        with storage_errors():
            boxes = np.asarray(store.read(label_set_key(label_set.id or 0)))
        n = sequence.frame_count
        exports.append(
            ExportSequence(
                name=sequence.name,
                store_root=store.root,
                calibration=_calibration(sequence),
                frame_indices=tuple(range(n)),
                labels=labels_from_array(boxes, n_frames=n),
                image_paths=_images(sequence, n),
            )
        )
    out_dir = Path(params.out_dir) if params.out_dir else data_dir / "exports" / params.name
    try:
        config = ExportConfig(
            split=params.split,
            val_sequences=tuple(params.val_sequences),
            val_fraction=params.val_fraction,
            software_version=__version__,
        )
        manifest = export_kitti(
            exports, out_dir, config, executor=executor, on_progress=on_progress
        )
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    totals = manifest.totals()
    try:
        path = str(out_dir.resolve().relative_to(data_dir.resolve()))
    except ValueError:
        path = str(out_dir.resolve())
    dataset = Dataset(
        name=params.name,
        path=path,
        params=params.model_dump(),
        manifest=manifest.to_json(),
        sequence_ids=[s.id for s in sequences if s.id is not None],
        frame_count=totals["frames"],
        label_count=totals["labels"],
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(dataset)
    session.flush()
    audit.record(
        session,
        user_id=actor_id,
        action="dataset.export",
        object_type="dataset",
        object_id=dataset.id,
        after={"name": params.name, "path": path, **totals},
    )
    session.commit()
    session.refresh(dataset)
    return dataset


def list_datasets(session: Session) -> list[Dataset]:
    return list(session.exec(select(Dataset).order_by(col(Dataset.id))))


def get_dataset(session: Session, *, dataset_id: int) -> Dataset:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise NotFound(f"dataset {dataset_id} not found")
    return dataset
