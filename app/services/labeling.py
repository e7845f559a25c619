"""Per-frame labels from a reviewed cluster run, and sparse pseudo-lidar frames."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterStatus, LabelSet, Sequence, utcnow
from app.services import audit
from app.services.clustering import latest_cluster_set, list_clusters
from app.services.errors import InvalidInput, NotFound
from app.services.review.labels import load_run
from app.services.review.progress import check_review
from app.services.sequences import get_sequence, require_frames
from app.services.storage import (
    ProgressCallback,
    current_labels_key,
    sequence_store,
    storage_errors,
)
from pipeline.cluster.far import cylinder_hull
from pipeline.executor import Executor, SerialExecutor
from pipeline.export.prepare import PinholeCamera, label_and_sparsify
from pipeline.export.sparsify_record import clear_sparsify_record, write_sparsify_record
from pipeline.labels import (
    FrameLabel,
    LabelConfig,
    label_sequence,
    labels_to_array,
    prepare_clusters,
)
from pipeline.sparsify import SparsifyConfig, StoredFrameSparsifier
from pipeline.store.arraystore import ArrayStore
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import MAP_POINTS_KEY, POSES_KEY, label_set_key


class LabelParams(BaseModel):
    """Typed parameters of ``labels.generate``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_range_m: float = Field(default=15.0, gt=0, description="Horizontal range limit, metres.")
    min_points_inside: int = Field(default=1, ge=0, description="Visibility check (0: off).")
    require_review: bool = Field(
        default=False,
        description="Refuse while the review is incomplete (else the labels are made and the job "
        "warns how much is left, e.g. '6 of 14 clusters not reviewed').",
    )


class SparsifyParams(BaseModel):
    """Typed parameters of ``frames.sparsify`` (defaults: the paper's 128 lines, -35..+35 deg)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    n_lines: int = Field(default=128, ge=1, le=4096)
    min_elevation_deg: float = -35.0
    max_elevation_deg: float = 35.0
    n_azimuth_bins: int | None = Field(default=512, ge=1)
    max_range_m: float | None = Field(default=None, gt=0)


def latest_label_set(session: Session, *, sequence_id: int) -> LabelSet | None:
    return session.exec(
        select(LabelSet)
        .where(LabelSet.sequence_id == sequence_id)
        .order_by(col(LabelSet.id).desc())
        .limit(1)
    ).first()


@dataclass(frozen=True)
class _LabelInputs:
    """What a label pass needs, checked: the sequence, its run, hulls and poses."""

    sequence: Sequence
    run_id: int
    cluster_ids: dict[int, int]  # cluster label -> database id
    hulls: dict[int, npt.NDArray[np.float64]]
    feet: dict[int, npt.NDArray[np.float64]]  # cluster label -> world foot (x, y, ground z)
    poses: npt.NDArray[np.float64]
    config: LabelConfig
    review_warning: str | None
    """Why the review is not finished (labels made anyway), or None."""


def _label_inputs(
    session: Session, *, data_dir: Path, sequence_id: int, params: LabelParams
) -> _LabelInputs:
    sequence = get_sequence(session, sequence_id=sequence_id)
    require_frames(sequence, command="labels")
    warning = check_review(session, sequence=sequence, require=params.require_review)
    run = latest_cluster_set(session, sequence_id=sequence_id)
    if run is None or run.id is None:
        raise InvalidInput(
            f"sequence {sequence.name!r} has no cluster run; cluster it first (the map.cluster job, or arborist cluster on the command line)"
        )
    if run.params.get("map_sha256") != sequence.map_params.get("sha256"):
        raise InvalidInput(
            f"the map of {sequence.name!r} changed after cluster run {run.id}; cluster it again"
        )
    accepted = [c for c in list_clusters(session, cluster_set_id=run.id)
                if c.status == ClusterStatus.accepted]  # fmt: skip
    if not accepted:
        raise InvalidInput(f"cluster run {run.id} has no accepted clusters; review it first")
    store = sequence_store(data_dir, sequence)
    with storage_errors():
        points = np.asarray(store.read(MAP_POINTS_KEY), dtype=np.float64)
        labels = np.asarray(store.read(current_labels_key(run)))
        poses = np.asarray(store.read(POSES_KEY))
    by_label = {c.label: c.id for c in accepted if c.id is not None}
    with_points = set(np.unique(labels[labels >= 0]).tolist())
    hulls = prepare_clusters(points, labels, sorted(k for k in by_label if k in with_points))
    hulls.update({c.label: _cylinder(c) for c in accepted if c.label not in with_points})
    feet = _feet(session, data_dir=data_dir, run_id=run.id, clusters=accepted, labels=labels)
    config = LabelConfig(max_range_m=params.max_range_m, min_points_inside=params.min_points_inside)
    return _LabelInputs(sequence, run.id, by_label, hulls, feet, poses, config, warning)


def _cylinder(cluster: Cluster) -> npt.NDArray[np.float64]:
    """The hull of a cluster without map points (a far tree, pipeline.cluster.far): the upright
    cylinder of its trunk centre (else box centre) and diameter (else its box's larger side),
    from its box's bottom to its top."""
    x = cluster.box_cx if cluster.trunk_x_m is None else cluster.trunk_x_m
    y = cluster.box_cy if cluster.trunk_y_m is None else cluster.trunk_y_m
    diameter = cluster.diameter_m or max(cluster.box_dx, cluster.box_dy)
    bottom = cluster.box_cz - cluster.box_dz / 2
    if not diameter > 0 or not cluster.box_dz > 0:
        raise InvalidInput(f"cluster {cluster.id} has no points and an empty box; draw it again")
    return cylinder_hull((x, y), diameter, bottom, bottom + cluster.box_dz)


def _feet(
    session: Session,
    *,
    data_dir: Path,
    run_id: int,
    clusters: list[Cluster],
    labels: npt.NDArray[np.integer],
) -> dict[int, npt.NDArray[np.float64]]:
    """Each cluster's foot: trunk centre (else box centre) at the run's ground height there.

    The height is the cluster's ``base_z_m`` (measured with the run's ground model when it was
    clustered or edited); a cluster without one (re-created drawings) gets the run's ground
    rebuilt under its points (:meth:`RunArrays.ground_height`). A cluster whose run has no ground
    to go by raises ``InvalidInput``: its box could not stand on the ground.
    """
    feet: dict[int, npt.NDArray[np.float64]] = {}
    arrays = None
    for c in clusters:
        x = c.box_cx if c.trunk_x_m is None else c.trunk_x_m
        y = c.box_cy if c.trunk_y_m is None else c.trunk_y_m
        z = c.base_z_m
        if z is None:
            arrays = arrays or load_run(session, data_dir=data_dir, cluster_set_id=run_id)
            height = arrays.ground_height(arrays.points[labels == c.label])
            if height is None:
                raise InvalidInput(
                    f"cluster {c.id} of run {run_id} has no ground under it; cluster again"
                )
            z = float(height(np.array([[x, y]]))[0])
        feet[c.label] = np.array([x, y, z], dtype=np.float64)
    return feet


def _record_label_set(
    session: Session,
    *,
    data_dir: Path,
    inputs: _LabelInputs,
    params: LabelParams,
    per_frame: tuple[tuple[FrameLabel, ...], ...],
    actor_id: int | None,
    job_id: int | None,
) -> LabelSet:
    """Store the boxes and add the LabelSet row and its audit entry (not committed)."""
    boxes = labels_to_array(per_frame)
    if len(boxes):  # cluster labels -> database ids
        boxes[:, 1] = [inputs.cluster_ids[int(lab)] for lab in boxes[:, 1]]
    label_set = LabelSet(
        sequence_id=inputs.sequence.id or 0,
        cluster_set_id=inputs.run_id,
        params={**params.model_dump(), "review_warning": inputs.review_warning},
        frame_count=len(per_frame),
        labeled_frame_count=sum(1 for f in per_frame if f),
        box_count=len(boxes),
        job_id=job_id,
    )
    session.add(label_set)
    session.flush()
    if label_set.id is None:
        raise RuntimeError("label set without id")
    store = sequence_store(data_dir, inputs.sequence)
    key = label_set_key(label_set.id)
    try:
        with storage_errors():
            store.write(key, np.ascontiguousarray(boxes, dtype=np.float64))
        audit.record(
            session,
            user_id=actor_id,
            action="labels.generate",
            object_type="label_set",
            object_id=label_set.id,
            after={
                "boxes": len(boxes),
                "frames": label_set.labeled_frame_count,
                "review_warning": inputs.review_warning,
            },
        )
    except BaseException:
        session.rollback()
        store.delete(key, missing_ok=True)
        raise
    return label_set


def _commit_label_set(session: Session, store: ArrayStore, label_set: LabelSet) -> LabelSet:
    try:
        session.commit()
    except BaseException:
        session.rollback()
        store.delete(label_set_key(label_set.id or 0), missing_ok=True)
        raise
    session.refresh(label_set)
    return label_set


def generate_labels(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: LabelParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
) -> LabelSet:
    """Label every frame with the accepted clusters of the latest run. Commits."""
    inputs = _label_inputs(session, data_dir=data_dir, sequence_id=sequence_id, params=params)
    store = sequence_store(data_dir, inputs.sequence)
    calib = inputs.sequence.calibration
    with storage_errors():
        per_frame = label_sequence(
            inputs.hulls,
            inputs.poses,
            StoredFrames(str(store.root)).points,
            config=inputs.config,
            feet=inputs.feet,
            executor=executor,
            on_progress=on_progress,
            fx_px=calib.get("fx"),
            fy_px=calib.get("fy"),
            cx_px=calib.get("cx"),
            cy_px=calib.get("cy"),
        )
    label_set = _record_label_set(
        session, data_dir=data_dir, inputs=inputs, params=params, per_frame=per_frame,
        actor_id=actor_id, job_id=job_id,
    )  # fmt: skip
    return _commit_label_set(session, store, label_set)


def generate_labels_and_sparsify(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: LabelParams,
    sparsify: SparsifyParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
) -> tuple[LabelSet, int]:
    """:func:`generate_labels` and :func:`sparsify_sequence` in one pass over the frames. Commits.

    Each frame is read and verified once (``pipeline.export.prepare.label_and_sparsify``); the
    label set, the sparse frames and the audit entries (``labels.generate`` and
    ``sequence.sparsify``) are those the two separate calls record, and so is the sequence's
    sparsify record (``sparse/sparsify.json``). The label checks run before any frame is read.
    Returns the label set and the total sparse point count. On an error no label set is
    recorded; sparse frames already rewritten stay, without a sparsify record (as after a failed
    ``sparsify_sequence``).
    """
    config = _sparsify_config(sparsify)
    inputs = _label_inputs(session, data_dir=data_dir, sequence_id=sequence_id, params=params)
    store = sequence_store(data_dir, inputs.sequence)
    calib = inputs.sequence.calibration
    camera = PinholeCamera(
        fx_px=calib.get("fx"), fy_px=calib.get("fy"), cx_px=calib.get("cx"),
        cy_px=calib.get("cy"), image_width_px=calib.get("image_width"),
    )  # fmt: skip
    clear_sparsify_record(store.root)
    with storage_errors():
        frames = label_and_sparsify(
            str(store.root), inputs.hulls, inputs.poses, label_config=inputs.config,
            sparsify_config=config, camera=camera, feet=inputs.feet, executor=executor,
            on_progress=on_progress,
        )  # fmt: skip
    write_sparsify_record(store.root, config)
    total = int(sum(f.sparse_points for f in frames))
    label_set = _record_label_set(
        session, data_dir=data_dir, inputs=inputs, params=params,
        per_frame=tuple(f.labels for f in frames), actor_id=actor_id, job_id=job_id,
    )  # fmt: skip
    _record_sparsify(session, inputs.sequence, sparsify, total, actor_id)
    return _commit_label_set(session, store, label_set), total


def _sparsify_config(params: SparsifyParams) -> SparsifyConfig:
    try:
        return SparsifyConfig(
            n_lines=params.n_lines,
            min_elevation_deg=params.min_elevation_deg,
            max_elevation_deg=params.max_elevation_deg,
            n_azimuth_bins=params.n_azimuth_bins,
            max_range_m=params.max_range_m,
        )
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


def _record_sparsify(
    session: Session, sequence: Sequence, params: SparsifyParams, total: int, actor_id: int | None
) -> None:
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.sparsify",
        object_type="sequence",
        object_id=sequence.id,
        after={**params.model_dump(), "points": total},
    )
    sequence.updated_at = utcnow()
    session.add(sequence)


def sparsify_sequence(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: SparsifyParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> int:
    """Write ``sparse/NNNNNN.points`` for every frame; returns the total sparse point count.

    The parameters used are recorded in the sequence's ``sparse/sparsify.json``
    (:mod:`pipeline.export.sparsify_record`; the export copies them into its manifest). The
    record is removed before the first frame is rewritten and written once every frame is: after
    a failed pass the sequence has none.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    require_frames(sequence, command="sparsify")
    store = sequence_store(data_dir, sequence)
    config = _sparsify_config(params)
    calib = sequence.calibration
    task = StoredFrameSparsifier(
        str(store.root),
        config,
        fx_px=calib.get("fx"),
        image_width_px=calib.get("image_width"),
        cx_px=calib.get("cx"),
        cy_px=calib.get("cy"),
        fy_px=calib.get("fy"),
    )
    clear_sparsify_record(store.root)
    with storage_errors():
        counts = (executor or SerialExecutor()).map(
            task, list(range(sequence.frame_count)), on_progress=on_progress
        )
    write_sparsify_record(store.root, config)
    total = int(sum(counts))
    _record_sparsify(session, sequence, params, total, actor_id)
    session.commit()
    return total


def require_label_set(session: Session, *, sequence: Sequence) -> LabelSet:
    label_set = latest_label_set(session, sequence_id=sequence.id or 0)
    if label_set is None:
        raise NotFound(
            f"sequence {sequence.name!r} has no labels; generate them first (the labels.generate job, or arborist labels)"
        )
    return label_set


class LabelJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    labels: LabelParams = Field(default_factory=LabelParams)
    sparsify: SparsifyParams | None = Field(
        default=None,
        description="Also write the sparse frames (as frames.sparsify), in the same pass over "
        "the frames: each frame is read once.",
    )


class SparsifyJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    sparsify: SparsifyParams = Field(default_factory=SparsifyParams)
