"""Trained detectors (the model registry), their training jobs, and detection / track runs."""

from __future__ import annotations

import dataclasses
from typing import Any

from fastapi import APIRouter, status
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel, Field

from app.api.deps import LeadUser, RuntimeDep, SessionDep, ViewerUser
from app.api.listing import Page
from app.api.params import BodyId, IdPath
from app.models import (
    DetectionRunPublic,
    JobPublic,
    ModelRunPublic,
    Role,
    TrackRunPublic,
)
from app.services import detection as detection_service
from app.services import jobs as job_service
from app.services import model_runs as model_service
from app.services import sequences as sequence_service
from app.services import tracking as tracking_service

router = APIRouter(prefix="/api", tags=["models"])


class TrainLaunched(BaseModel):
    model: ModelRunPublic
    job: JobPublic


class DetectRequest(BaseModel):
    sequence_id: BodyId
    frames: str | None = Field(default=None, max_length=64, description="a:b:step")


@router.get("/models")
def list_models(_user: ViewerUser, session: SessionDep) -> Page[ModelRunPublic]:
    data = [ModelRunPublic.model_validate(m) for m in model_service.list_model_runs(session)]
    return Page(data=data, count=len(data))


@router.post("/models/train", status_code=status.HTTP_201_CREATED)
def train_model(
    body: model_service.TrainSpec, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> TrainLaunched:
    """Check the spec now (4xx on bad input), register the model and queue its training."""
    run, job = model_service.launch_training(
        session, data_dir=runtime.settings.data_dir, spec=body, actor_id=lead.id,
        actor_role=Role(lead.role), export_roots=runtime.settings.allowed_export_roots,
    )  # fmt: skip
    return TrainLaunched(
        model=ModelRunPublic.model_validate(run), job=JobPublic.model_validate(job)
    )


@router.get("/models/{model_run_id}")
def get_model(model_run_id: IdPath, _user: ViewerUser, session: SessionDep) -> ModelRunPublic:
    return ModelRunPublic.model_validate(
        model_service.get_model_run(session, model_run_id=model_run_id)
    )


@router.get("/models/{model_run_id}/checkpoint")
def download_checkpoint(
    model_run_id: IdPath, _lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> FileResponse:
    """The best checkpoint, streamed from disk."""
    run = model_service.get_model_run(session, model_run_id=model_run_id)
    path = model_service.checkpoint_file(run, data_dir=runtime.settings.data_dir)
    return FileResponse(
        path, media_type="application/octet-stream", filename=f"{run.name}-{path.name}"
    )


@router.delete("/models/{model_run_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_model(
    model_run_id: IdPath, lead: LeadUser, session: SessionDep, runtime: RuntimeDep
) -> Response:
    model_service.delete_model_run(
        session, model_run_id=model_run_id, data_dir=runtime.settings.data_dir, actor_id=lead.id
    )
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/models/{model_run_id}/detect", status_code=status.HTTP_202_ACCEPTED)
def detect_on_sequence(
    model_run_id: IdPath, body: DetectRequest, lead: LeadUser, session: SessionDep
) -> JobPublic:
    """Queue ``model.detect`` of this (trained) model over frames of a sequence."""
    run = model_service.get_model_run(session, model_run_id=model_run_id)
    model_service.ready_model(session, name=run.name)
    sequence = sequence_service.get_sequence(session, sequence_id=body.sequence_id)
    if body.frames:
        detection_service.parse_frames(body.frames, sequence.frame_count)
    job = job_service.enqueue(
        session,
        kind="model.detect",
        params={"sequence_id": body.sequence_id, "model": run.name, "frames": body.frames},
        actor_id=lead.id,
        actor_role=Role(lead.role),
        sequence_id=body.sequence_id,
    )
    return JobPublic.model_validate(job)


@router.get("/sequences/{sequence_id}/detection-runs")
def list_detection_runs(
    sequence_id: IdPath, _user: ViewerUser, session: SessionDep
) -> Page[DetectionRunPublic]:
    rows = detection_service.list_detection_runs(session, sequence_id=sequence_id)
    data = [DetectionRunPublic.model_validate(r) for r in rows]
    return Page(data=data, count=len(data))


@router.get("/detection-runs/{run_id}/detections")
def detection_rows(
    run_id: IdPath, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """The run's detections per frame (camera frame of each frame), for the review layer."""
    run = detection_service.get_detection_run(session, run_id=run_id)
    sequence = sequence_service.get_sequence(session, sequence_id=run.sequence_id)
    found = detection_service.read_detections(
        data_dir=runtime.settings.data_dir, sequence=sequence, run=run
    )
    frames = {str(i): [dataclasses.asdict(d) for d in dets] for i, dets in found.items()}
    return {"run": DetectionRunPublic.model_validate(run).model_dump(mode="json"), "frames": frames}


@router.get("/sequences/{sequence_id}/track-runs")
def list_track_runs(
    sequence_id: IdPath, _user: ViewerUser, session: SessionDep
) -> Page[TrackRunPublic]:
    rows = tracking_service.list_track_runs(session, sequence_id=sequence_id)
    data = [TrackRunPublic.model_validate(r) for r in rows]
    return Page(data=data, count=len(data))


@router.get("/track-runs/{run_id}/tree-map")
def tree_map(
    run_id: IdPath, _user: ViewerUser, session: SessionDep, runtime: RuntimeDep
) -> dict[str, Any]:
    """The run's tree map (world frame), one row per confirmed track."""
    run = tracking_service.get_track_run(session, run_id=run_id)
    sequence = sequence_service.get_sequence(session, sequence_id=run.sequence_id)
    rows = tracking_service.tree_map_rows(
        data_dir=runtime.settings.data_dir, sequence=sequence, run=run
    )
    return {"run": TrackRunPublic.model_validate(run).model_dump(mode="json"), "trees": rows}
