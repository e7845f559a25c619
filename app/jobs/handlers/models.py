"""The learning half's jobs: ``model.train``, ``model.detect``, ``map.track``, ``map.evaluate``."""

from __future__ import annotations

import contextlib
from typing import Any

from app.db.engine import session_scope
from app.jobs.context import JobCancelled, JobContext
from app.jobs.handlers.stage import stage
from app.services import detection as detection_service
from app.services import evaluation as evaluation_service
from app.services import model_runs as model_service
from app.services import tracking as tracking_service


def train(ctx: JobContext, params: model_service.TrainSpec) -> dict[str, Any]:
    """Train (a re-queued job resumes from ``checkpoint_last.pt``); cancellable between batches."""
    attempt_note = "resuming" if _has_checkpoint(ctx, params) else "starting"
    ctx.progress(0.0, f"{attempt_note} training of {params.name}", force=True)

    def progress(fraction: float, message: str) -> None:
        # A cancellation is seen by should_stop: the trainer stops cleanly after saving.
        with contextlib.suppress(JobCancelled):
            ctx.progress(fraction, message, force=True)

    with session_scope(ctx.engine) as session:
        run = model_service.train_model(
            session,
            data_dir=ctx.settings.data_dir,
            spec=params,
            actor_id=None,
            job_id=ctx.job_id,
            on_progress=progress,
            should_stop=lambda: ctx.cancelled,
            export_roots=ctx.settings.allowed_export_roots,
        )
        result = {
            "model_run_id": run.id,
            "name": run.name,
            "status": str(run.status),
            "epochs": run.epochs_done,
            "checkpoint_bytes": run.checkpoint_bytes,
        }
    ctx.check_cancelled()
    return result


def _has_checkpoint(ctx: JobContext, params: model_service.TrainSpec) -> bool:
    folder = model_service.models_dir(ctx.settings.data_dir, params.name)
    return (folder / model_service.LAST_CHECKPOINT).is_file()


def detect(ctx: JobContext, params: detection_service.DetectJobParams) -> dict[str, Any]:
    message = f"detecting trees with {params.model}"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        run = detection_service.detect(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            model=params.model,
            frames=params.frames,
            baseline=params.baseline,
            actor_id=None,
            executor=executor,
            on_progress=progress,
            job_id=ctx.job_id,
        )
        return {
            "detection_run_id": run.id,
            "frames": len(run.frames),
            "detections": run.detection_count,
        }


def track(ctx: JobContext, params: tracking_service.TrackJobParams) -> dict[str, Any]:
    message = f"tracking the trees detected by {params.model}"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        run = tracking_service.track(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            model=params.model,
            params=params.tracker,
            actor_id=None,
            executor=executor,
            on_progress=progress,
            job_id=ctx.job_id,
        )
        return {"track_run_id": run.id, "trees": run.tree_count}


def evaluate(ctx: JobContext, params: evaluation_service.EvaluateJobParams) -> dict[str, Any]:
    message = f"evaluating {', '.join(params.models)} against the ground truth"
    with stage(ctx, end=0.99, message=message) as (session, executor, progress):
        evaluation = evaluation_service.evaluate(
            session,
            data_dir=ctx.settings.data_dir,
            sequence_id=params.sequence_id,
            models=params.models,
            track=params.track,
            actor_id=None,
            executor=executor,
            on_progress=progress,
            job_id=ctx.job_id,
        )
        return {"evaluation_id": evaluation.id, "files": evaluation.files}
