"""Export reviewed, labeled, sparsified sequences as a KITTI-style training set (a Dataset row)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlmodel import Session, col, select

from app import __version__
from app.models import Cluster, Dataset, LabelSet, Sequence
from app.services import audit
from app.services.errors import Conflict, InvalidInput, NotFound
from app.services.labeling import require_label_set
from app.services.review.progress import check_review
from app.services.sequences import get_sequence_by_name, require_frames
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.executor import Executor
from pipeline.export.kitti_export import ExportSequence, export_kitti
from pipeline.export.manifest import ExportConfig
from pipeline.export.sparsify_record import read_sparsify_record
from pipeline.io.sequence.records import Calibration
from pipeline.labels import labels_from_array
from pipeline.store.layout import label_set_key

IMAGE_DIRS = ("left", "image_2")
NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$"
"""Names of datasets and of each folder of ``out_dir``: like sequence names, never ``.``/``..``."""
_NAME = re.compile(NAME_PATTERN)


class ExportParams(BaseModel):
    """Typed parameters of ``dataset.export``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=128, pattern=NAME_PATTERN)
    sequences: list[str] = Field(min_length=1, description="Sequence names, in output order.")
    split: Literal["by_sequence", "all_train"] = "by_sequence"
    val_sequences: list[str] = Field(default_factory=list)
    val_fraction: float = Field(default=0.2, ge=0, lt=1)
    require_review: bool = Field(
        default=False,
        description="Refuse when a sequence's review is incomplete (else export and warn how "
        "much is left, e.g. '6 of 14 clusters not reviewed').",
    )
    out_dir: str | None = Field(
        default=None,
        max_length=1024,
        description="Default: <data dir>/exports/<name>. A relative path is taken inside the first "
        "export root; an absolute one must lie strictly inside an export root "
        "(ARBORIST_EXPORT_ROOTS). Every folder name follows the dataset name rule: no '.', '..'.",
    )

    @field_validator("out_dir")
    @classmethod
    def _no_dot_folders(cls, value: str | None) -> str | None:
        if value is not None:
            try:
                _folder_parts(value)
            except InvalidInput as exc:
                raise ValueError(exc.detail) from None
        return value


def _folder_parts(wanted: str) -> tuple[bool, list[str]]:
    """``(absolute, folder names)`` of an export path; InvalidInput for a name that is not allowed."""
    if "\x00" in wanted or "\\" in wanted or not wanted.strip():
        raise InvalidInput("out_dir: not a usable path")
    absolute = wanted.startswith("/")
    parts = wanted.strip("/").split("/") if wanted.strip("/") else []
    for part in parts:
        if not _NAME.match(part) or len(part) > 128:
            raise InvalidInput(
                f"out_dir: folder name {part[:32]!r} is not allowed (letters, digits, '_', '-' "
                "and '.', not starting with '.'; no '.' or '..')"
            )
    return absolute, parts


def resolve_export_dir(*, name: str, out_dir: str | None, export_roots: list[Path]) -> Path:
    """Where an export goes: strictly inside one of ``export_roots`` (resolved), else InvalidInput.

    Nothing is created. Refused: ``.``, ``..``, empty or hidden folder names, NUL bytes and
    backslashes, a path that leaves its root (through a symbolic link), and a root itself. A
    relative ``out_dir`` (or none: ``name``) is taken inside the first root.
    """
    if not export_roots:
        raise InvalidInput("no export folders are configured")
    roots = [Path(r).expanduser().resolve() for r in export_roots]
    absolute, parts = _folder_parts(name if out_dir is None else out_dir)
    root = roots[0]
    if absolute:
        path = Path("/", *parts)
        found = next((r for r in roots if path == r or r in path.parents), None)
        if found is None:
            allowed = ", ".join(str(r) for r in roots)
            raise InvalidInput(f"out_dir must lie inside an export folder ({allowed})")
        root, parts = found, list(path.relative_to(found).parts)
    if not parts:
        raise InvalidInput("out_dir must name a folder inside the export folder, not the folder")
    resolved = root.joinpath(*parts).resolve()  # a symbolic link on the way must not lead out
    if root not in resolved.parents:
        raise InvalidInput("out_dir leaves the export folder (through a symbolic link)")
    return resolved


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
            "generate them again (the labels.generate job, or arborist labels)"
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
    export_roots: list[Path] | None = None,
) -> Dataset:
    """Write the export and record it. Commits.

    A sequence whose review is incomplete is exported with a warning in
    ``dataset.params["review_warnings"]`` (one sentence each), or refused (InvalidInput, before
    anything is written) with ``params.require_review``.

    ``export_roots`` (default ``[data_dir / "exports"]``) are the folders the export may be written
    into (see :func:`resolve_export_dir`); a destination outside them is refused before anything is
    read or created.
    """
    out_dir = resolve_export_dir(
        name=params.name,
        out_dir=params.out_dir,
        export_roots=export_roots if export_roots is not None else [data_dir / "exports"],
    )
    if session.exec(select(Dataset).where(Dataset.name == params.name)).first() is not None:
        raise Conflict(f"a dataset named {params.name!r} already exists")
    if len(set(params.sequences)) != len(params.sequences):
        raise InvalidInput("a sequence is listed twice")
    exports: list[ExportSequence] = []
    sequences = [get_sequence_by_name(session, name=name) for name in params.sequences]
    warnings = [
        w
        for s in sequences
        if (w := check_review(session, sequence=s, require=params.require_review)) is not None
    ]
    for sequence in sequences:
        require_frames(sequence, command="the KITTI export")
        label_set = require_label_set(session, sequence=sequence)
        _check_fresh(session, sequence, label_set)
        store = sequence_store(data_dir, sequence)
        with storage_errors():
            boxes = np.asarray(store.read(label_set_key(label_set.id or 0)))
        try:
            sparsify = read_sparsify_record(store.root)
        except ValueError as exc:
            raise InvalidInput(f"{exc}; sparsify {sequence.name!r} again") from exc
        n = sequence.frame_count
        exports.append(
            ExportSequence(
                name=sequence.name,
                store_root=store.root,
                calibration=_calibration(sequence),
                frame_indices=tuple(range(n)),
                labels=labels_from_array(boxes, n_frames=n),
                image_paths=_images(sequence, n),
                sparsify=sparsify,
            )
        )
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
        params={**params.model_dump(), "review_warnings": warnings},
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
        after={"name": params.name, "path": path, **totals, "review_warnings": warnings},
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
