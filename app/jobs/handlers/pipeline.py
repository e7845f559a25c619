"""Pipeline stage jobs: each runs one service with the settings' executor and the job's progress."""

from __future__ import annotations

from typing import Any

from app.db.engine import session_scope
from app.jobs.context import JobContext
from app.jobs.handlers.stage import stage
from app.services import clustering as clustering_service
from app.services import detection as detection_service
from app.services import exports as export_service
from app.services import labeling as labeling_service
from app.services import mapping as mapping_service


def fuse(ctx: JobContext, params: mapping_service.FuseJobParams) -> dict[str, Any]:
    message = "fusing the posed frames into a global map"
    with stage(ctx, message=message) as (session, executor, progress):
        sequence = mapping_service.fuse_sequence(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            params=params.fuse,
            actor_id=None,
            executor=executor,
            on_progress=progress,
        )
        return {"sequence_id": sequence.id, "map_point_count": sequence.map_point_count}


def cluster(ctx: JobContext, params: clustering_service.ClusterJobParams) -> dict[str, Any]:
    ctx.progress(0.05, "removing the ground and clustering", force=True)
    with session_scope(ctx.engine) as session:
        run = clustering_service.cluster_sequence(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            params=params.cluster,
            actor_id=None,
            job_id=ctx.job_id,
        )
        clusters = clustering_service.list_clusters(session, cluster_set_id=run.id or 0)
    counts: dict[str, int] = {}
    for c in clusters:
        counts[str(c.status)] = counts.get(str(c.status), 0) + 1
    return {
        "cluster_set_id": run.id,
        "clusters": len(clusters),
        "by_status": counts,
        "summary": run.params.get("summary"),
    }


def seed_review(ctx: JobContext, params: clustering_service.SeedJobParams) -> dict[str, Any]:
    """``map.seed_review``: a new clustering run proposing the trees of a tree map."""
    ctx.progress(0.05, "cutting the mapped trees out of the map", force=True)
    with session_scope(ctx.engine) as session:
        run = clustering_service.cluster_from_tree_map(
            session, data_dir=ctx.settings.data_dir, sequence_id=params.sequence_id,
            track_run_id=params.track_run_id, params=params.seed, actor_id=None,
            job_id=ctx.job_id,
        )  # fmt: skip
    return {
        "cluster_set_id": run.id,
        "clusters": run.cluster_count,
        "track_run_id": run.params.get("track_run_id"),
        "source": run.params.get("source"),
        "summary": run.params.get("summary"),
    }


def labels(ctx: JobContext, params: labeling_service.LabelJobParams) -> dict[str, Any]:
    """``labels.generate``; with ``sparsify`` set, the sparse frames too, in the same pass."""
    extra: dict[str, Any] = {}
    what = "labels" if params.sparsify is None else "labels and sparse frames"
    message = f"deriving per-frame {what} from the reviewed clusters"
    with stage(ctx, message=message) as (session, executor, progress):
        if params.sparsify is None:
            label_set = labeling_service.generate_labels(
                session, data_dir=ctx.settings.data_dir, sequence_id=params.sequence_id,
                params=params.labels, actor_id=None, executor=executor, on_progress=progress,
                job_id=ctx.job_id,
            )  # fmt: skip
        else:
            label_set, extra["sparse_points"] = labeling_service.generate_labels_and_sparsify(
                session, data_dir=ctx.settings.data_dir, sequence_id=params.sequence_id,
                params=params.labels, sparsify=params.sparsify, actor_id=None,
                executor=executor, on_progress=progress, job_id=ctx.job_id,
            )  # fmt: skip
        review_warning = label_set.params.get("review_warning")
        return {
            "label_set_id": label_set.id,
            "boxes": label_set.box_count,
            "labeled_frames": label_set.labeled_frame_count,
            "review_warning": review_warning,
            **({"warning": review_warning} if review_warning else {}),  # the dashboard flags it
            **extra,
        }


def sparsify(ctx: JobContext, params: labeling_service.SparsifyJobParams) -> dict[str, Any]:
    message = "sparsifying the frames to pseudo-lidar sweeps"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        total = labeling_service.sparsify_sequence(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            params=params.sparsify,
            actor_id=None,
            executor=executor,
            on_progress=progress,
        )
    return {"sequence_id": params.sequence_id, "sparse_points": total}


def export(ctx: JobContext, params: export_service.ExportParams) -> dict[str, Any]:
    message = f"exporting the dataset {params.name}"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        dataset = export_service.export_dataset(
            session,
            data_dir=ctx.settings.data_dir,
            params=params,
            actor_id=None,
            executor=executor,
            on_progress=progress,
            job_id=ctx.job_id,
            export_roots=ctx.settings.allowed_export_roots,
        )
        review_warnings = dataset.params.get("review_warnings") or []
        return {
            "dataset_id": dataset.id,
            "path": dataset.path,
            "frames": dataset.frame_count,
            "review_warnings": review_warnings,
            **({"warning": "; ".join(review_warnings)} if review_warnings else {}),
        }


def baseline(ctx: JobContext, params: detection_service.BaselineJobParams) -> dict[str, Any]:
    message = "running the single-frame DBSCAN baseline on every frame"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        count = detection_service.run_baseline(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            params=params.baseline,
            actor_id=None,
            executor=executor,
            on_progress=progress,
        )
    return {"sequence_id": params.sequence_id, "detections": count}
