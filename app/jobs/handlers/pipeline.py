"""Pipeline stage jobs: map fusion and clustering (each a pure pipeline function behind a service)."""

from __future__ import annotations

from typing import Any

from app.db.engine import session_scope
from app.jobs.context import JobContext
from app.jobs.executors import make_executor
from app.services import clustering as clustering_service
from app.services import detection as detection_service
from app.services import exports as export_service
from app.services import labeling as labeling_service
from app.services import mapping as mapping_service


def fuse(ctx: JobContext, params: mapping_service.FuseJobParams) -> dict[str, Any]:
    executor = make_executor(ctx.settings)
    try:
        with session_scope(ctx.engine) as session:
            sequence = mapping_service.fuse_sequence(
                session,
                data_dir=ctx.settings.data_dir,
                sequence_id=params.sequence_id,
                params=params.fuse,
                actor_id=None,
                executor=executor,
                on_progress=ctx.progress_callback(0.0, 0.95),
            )
    finally:
        executor.close()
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
    return {"cluster_set_id": run.id, "clusters": len(clusters), "by_status": counts}


def labels(ctx: JobContext, params: labeling_service.LabelJobParams) -> dict[str, Any]:
    executor = make_executor(ctx.settings)
    try:
        with session_scope(ctx.engine) as session:
            label_set = labeling_service.generate_labels(
                session,
                data_dir=ctx.settings.data_dir,
                sequence_id=params.sequence_id,
                params=params.labels,
                actor_id=None,
                executor=executor,
                on_progress=ctx.progress_callback(0.0, 0.95),
                job_id=ctx.job_id,
            )
    finally:
        executor.close()
    return {
        "label_set_id": label_set.id,
        "boxes": label_set.box_count,
        "labeled_frames": label_set.labeled_frame_count,
    }


def sparsify(ctx: JobContext, params: labeling_service.SparsifyJobParams) -> dict[str, Any]:
    executor = make_executor(ctx.settings)
    try:
        with session_scope(ctx.engine) as session:
            total = labeling_service.sparsify_sequence(
                session,
                data_dir=ctx.settings.data_dir,
                sequence_id=params.sequence_id,
                params=params.sparsify,
                actor_id=None,
                executor=executor,
                on_progress=ctx.progress_callback(0.0, 0.99),
            )
    finally:
        executor.close()
    return {"sequence_id": params.sequence_id, "sparse_points": total}


def export(ctx: JobContext, params: export_service.ExportParams) -> dict[str, Any]:
    executor = make_executor(ctx.settings)
    try:
        with session_scope(ctx.engine) as session:
            dataset = export_service.export_dataset(
                session,
                data_dir=ctx.settings.data_dir,
                params=params,
                actor_id=None,
                executor=executor,
                on_progress=ctx.progress_callback(0.0, 0.99),
                job_id=ctx.job_id,
            )
    finally:
        executor.close()
    return {"dataset_id": dataset.id, "path": dataset.path, "frames": dataset.frame_count}


def baseline(ctx: JobContext, params: detection_service.BaselineJobParams) -> dict[str, Any]:
    executor = make_executor(ctx.settings)
    try:
        with session_scope(ctx.engine) as session:
            count = detection_service.run_baseline(
                session,
                data_dir=ctx.settings.data_dir,
                sequence_id=params.sequence_id,
                params=params.baseline,
                actor_id=None,
                executor=executor,
                on_progress=ctx.progress_callback(0.0, 0.99),
            )
    finally:
        executor.close()
    return {"sequence_id": params.sequence_id, "detections": count}
