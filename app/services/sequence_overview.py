"""What a sequence's pages show: the status of each pipeline stage, the next step, a top-down map.

``sequence_status`` reads what the stages stored (frames, the map, clustering runs, review decisions,
label sets, the sparsify record, exports), never a flag that says "ready" for everything.
``map_preview`` thins the fused map to a few thousand points for a browser plot.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterSet, Dataset, LabelSet, Sequence, SequenceStatus
from app.services.review.progress import review_progress
from app.services.sequences import get_sequence, storage_path
from pipeline.export.sparsify_record import SPARSIFY_RECORD_PATH
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import MAP_POINTS_KEY


@dataclass(frozen=True)
class NextStep:
    """What to do next with a sequence: a job kind to launch, or the review view to open.

    ``kind`` is a job kind name (``map.fuse`` ...) or ``"review"`` (open the review view) or
    ``None`` (nothing left, or nothing the dashboard can do, e.g. a failed ingest).
    """

    kind: str | None
    label: str
    explanation: str


def _latest_run(session: Session, sequence_id: int) -> ClusterSet | None:
    return session.exec(
        select(ClusterSet)
        .where(ClusterSet.sequence_id == sequence_id)
        .order_by(col(ClusterSet.id).desc())
        .limit(1)
    ).first()


def _latest_labels(session: Session, sequence_id: int) -> LabelSet | None:
    return session.exec(
        select(LabelSet)
        .where(LabelSet.sequence_id == sequence_id)
        .order_by(col(LabelSet.id).desc())
        .limit(1)
    ).first()


def _exports_of(session: Session, sequence_id: int) -> list[Dataset]:
    rows = session.exec(select(Dataset).order_by(col(Dataset.id))).all()
    return [d for d in rows if sequence_id in (d.sequence_ids or [])]


def _labels_fresh(session: Session, label_set: LabelSet) -> bool:
    """Labels are stale when a cluster of their run was reviewed after they were made."""
    last = session.exec(
        select(Cluster.reviewed_at)
        .where(Cluster.cluster_set_id == label_set.cluster_set_id)
        .where(col(Cluster.reviewed_at).is_not(None))
        .order_by(col(Cluster.reviewed_at).desc())
        .limit(1)
    ).first()
    return last is None or last <= label_set.created_at


def sequence_status(session: Session, *, sequence: Sequence, data_dir: Path) -> dict[str, Any]:
    """Per-stage status of one sequence and its next step (a JSON-able dict).

    Keys: ``sequence_id``, ``name``, ``stages`` (a list of ``{"stage", "done", "detail"}`` in
    pipeline order: ingested, fused, clustered, reviewed, labelled, sparsified, exported),
    ``review`` (the counts of :func:`review_progress`), ``cluster_set_id``, ``label_set_id``,
    ``dataset_ids`` and ``next`` (``{"kind", "label", "explanation"}``).
    """
    sid = int(sequence.id or 0)
    ingested = sequence.status == SequenceStatus.ready and sequence.frame_count > 0
    fused = sequence.map_point_count > 0
    run = _latest_run(session, sid)
    progress = review_progress(session, sequence_id=sid)
    total = progress.proposed + progress.accepted + progress.deleted + progress.candidate
    clustered = run is not None
    reviewed = clustered and total > 0 and (sequence.review_complete or progress.remaining == 0)
    label_set = _latest_labels(session, sid)
    labelled = (
        label_set is not None
        and run is not None
        and label_set.cluster_set_id == run.id
        and _labels_fresh(session, label_set)
    )
    root = storage_path(data_dir, sequence) if sequence.storage_dir else None
    sparsified = bool(root is not None and (root / SPARSIFY_RECORD_PATH).is_file())
    exports = _exports_of(session, sid)
    exported = bool(exports) and labelled and label_set is not None
    if exported and label_set is not None:
        exported = any(d.created_at >= label_set.created_at for d in exports)

    ingest_detail = {
        SequenceStatus.registered: "registered, no frames yet",
        SequenceStatus.ingesting: "ingesting",
        SequenceStatus.failed: "ingest failed",
    }.get(SequenceStatus(sequence.status), f"{sequence.frame_count:,} frames")
    stages = [
        {"stage": "ingested", "done": ingested, "detail": ingest_detail},
        {
            "stage": "fused",
            "done": fused,
            "detail": f"{sequence.map_point_count:,} map points" if fused else "no map yet",
        },
        {
            "stage": "clustered",
            "done": clustered,
            "detail": (
                f"run {run.id}: {total} clusters ({progress.candidate} of them candidates)"
                if run is not None
                else "not clustered yet"
            ),
        },
        {
            "stage": "reviewed",
            "done": reviewed,
            "detail": (
                f"reviewed {progress.reviewed} of {progress.reviewed + progress.remaining}"
                + (" (marked complete)" if sequence.review_complete else "")
                if clustered
                else "nothing to review yet"
            ),
        },
        {
            "stage": "labelled",
            "done": labelled,
            "detail": (
                f"{label_set.box_count} boxes in {label_set.labeled_frame_count} frames"
                if labelled and label_set is not None
                else ("labels are older than the review" if label_set is not None else "no labels")
            ),
        },
        {
            "stage": "sparsified",
            "done": sparsified,
            "detail": "sparse frames written" if sparsified else "no sparse frames",
        },
        {
            "stage": "exported",
            "done": exported,
            "detail": (", ".join(d.name for d in exports) if exports else "not exported yet"),
        },
    ]
    step = _next_step(
        sequence=sequence, ingested=ingested, fused=fused, run=run, total=total,
        remaining=progress.remaining, reviewed=reviewed, labelled=labelled,
        sparsified=sparsified, exported=exported,
    )  # fmt: skip
    return {
        "sequence_id": sid,
        "name": sequence.name,
        "stages": stages,
        "review": progress.model_dump(mode="json"),
        "cluster_set_id": None if run is None else run.id,
        "label_set_id": None if label_set is None else label_set.id,
        "dataset_ids": [d.id for d in exports],
        "next": {"kind": step.kind, "label": step.label, "explanation": step.explanation},
    }


def _next_step(
    *,
    sequence: Sequence,
    ingested: bool,
    fused: bool,
    run: ClusterSet | None,
    total: int,
    remaining: int,
    reviewed: bool,
    labelled: bool,
    sparsified: bool,
    exported: bool,
) -> NextStep:
    if sequence.status == SequenceStatus.failed:
        return NextStep(None, "Ingest failed", "Its ingest job failed: see the job's error.")
    if not ingested:
        return NextStep(None, "Ingesting", "Frames are still being imported.")
    if not fused:
        return NextStep(
            "map.fuse", "Fuse the map", "Fuse the posed frames into a global map (map.fuse)."
        )
    if run is None:
        return NextStep(
            "map.cluster",
            "Cluster the trees",
            "Not clustered yet: remove the ground and cluster the map into tree proposals "
            "(map.cluster); then review them.",
        )
    if total == 0:
        return NextStep(
            "map.cluster",
            "Cluster again",
            "The last clustering run found 0 clusters: run it again with other parameters "
            "(a smaller min cluster points, or another ground method).",
        )
    if not reviewed:
        return NextStep(
            "review",
            "Review the clusters",
            f"{remaining} proposed cluster(s) wait for review in the 3-D view.",
        )
    if not labelled:
        return NextStep(
            "labels.generate",
            "Generate labels",
            "Derive per-frame boxes from the reviewed clusters (labels.generate).",
        )
    if not sparsified:
        return NextStep(
            "frames.sparsify",
            "Sparsify frames",
            "Turn the frames into pseudo-lidar sweeps for training (frames.sparsify).",
        )
    if not exported:
        return NextStep(
            "dataset.export",
            "Export the dataset",
            "Write a KITTI-style training set (dataset.export); then download it.",
        )
    return NextStep(None, "Done", "Exported: download it from Datasets.")


def map_preview(
    session: Session, *, sequence_id: int, data_dir: Path, max_points: int = 4000
) -> dict[str, Any]:
    """A top-down preview: at most ``max_points`` map points (x, y in metres, world frame), the
    clusters of the latest run (box centre, footprint, status) and the bounds of both.

    Keys: ``points`` (list of ``[x, y]``, rounded to 1 cm), ``point_count`` (of the whole map),
    ``clusters`` (``{"id", "x", "y", "dx", "dy", "yaw", "status", "diameter_m"}``), ``bounds``
    (``[xmin, ymin, xmax, ymax]`` of the whole map and the cluster footprints, or None when there
    is nothing to draw).
    """
    if max_points < 1:
        raise ValueError("max_points must be at least 1")
    sequence = get_sequence(session, sequence_id=sequence_id)
    points = np.zeros((0, 2))
    extent: list[np.ndarray] = []
    if sequence.map_point_count > 0 and sequence.storage_dir:
        store = ArrayStore(storage_path(data_dir, sequence))
        if store.exists(MAP_POINTS_KEY):
            full = np.asarray(store.read(MAP_POINTS_KEY)[:, :2], dtype=np.float64)
            full = full[np.isfinite(full).all(axis=1)]
            step = max(1, int(np.ceil(len(full) / max_points)))
            points = full[::step]
            if len(full):
                extent += [full.min(axis=0), full.max(axis=0)]
    run = _latest_run(session, sequence_id)
    clusters: list[dict[str, Any]] = []
    if run is not None:
        rows = session.exec(
            select(Cluster)
            .where(Cluster.cluster_set_id == run.id, col(Cluster.point_count) > 0)
            .order_by(col(Cluster.id))
        ).all()
        clusters = [
            {
                "id": c.id,
                "x": round(c.box_cx, 3),
                "y": round(c.box_cy, 3),
                "dx": round(c.box_dx, 3),
                "dy": round(c.box_dy, 3),
                "yaw": round(c.box_yaw, 4),
                "status": str(c.status),
                "diameter_m": c.diameter_m,
            }
            for c in rows
        ]
    for c in clusters:
        half = np.array([c["dx"], c["dy"]]) / 2
        extent += [np.array([c["x"], c["y"]]) - half, np.array([c["x"], c["y"]]) + half]
    corners = np.array(extent)
    bounds = (
        [*np.round(corners.min(axis=0), 3).tolist(), *np.round(corners.max(axis=0), 3).tolist()]
        if len(corners)
        else None
    )
    return {
        "sequence_id": sequence_id,
        "point_count": sequence.map_point_count,
        "points": np.round(points, 2).tolist(),
        "cluster_set_id": None if run is None else run.id,
        "clusters": clusters,
        "bounds": bounds,
    }
