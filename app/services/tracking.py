"""The tracker over a stored detection run: per-frame tracks and the tree map of a sequence.

:func:`track` takes the latest detection run of a detector on a sequence (running the detector
first when there is none), tracks it in the world frame with the sequence's poses
(:func:`pipeline.tracking.track_sequence`) and records a :class:`~app.models.TrackRun`. The tree
map goes to the store as ``trackruns/<id>/tree_map`` (rows id, x, y, diameter, diameter sd,
observations, first frame, last frame; world frame), the per-frame confirmed tracks as
``trackruns/<id>/tracks``; the tracker's own files (``tree_map.csv``, ``tree_map.geojson``,
``tree_map.ply``, ``tracks/NNNNNN.txt``) are written once into the run's folder
``<sequence dir>/trackruns/<id>/files/``, which ``--out`` copies.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import DetectionRun, ModelRun, Sequence, TrackRun
from app.services import audit
from app.services import detection as detection_service
from app.services.errors import InvalidInput, NotFound
from app.services.exports import _calibration as sequence_calibration
from app.services.sequences import get_sequence, require_frames
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.executor import Executor
from pipeline.io.formats.kitti import calib_from_intrinsics
from pipeline.store.layout import POSES_KEY, POSES_REFINED_KEY, track_run_key

if TYPE_CHECKING:
    from pipeline.tracking import TrackerConfig, TrackingResult


class TrackerParams(BaseModel):
    """The tracker's parameters (:class:`pipeline.tracking.TrackerConfig`, the paper's defaults)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    measurement_sd_m: tuple[float, float, float] | None = Field(
        default=None,
        description="Measurement noise R (sd of x, y, diameter, metres); None: the model's "
        "validation errors recorded with it, else the tracker's default (0.15, 0.10, 0.05).",
    )
    process_sd_m: tuple[float, float, float] = (0.01, 0.01, 0.005)
    gate_probability: float = Field(default=0.95, gt=0, lt=1)
    gate_dof: int = Field(default=3, ge=1)
    min_hits: int = Field(default=3, ge=1)
    max_age_frames: int = Field(default=100, ge=1)
    tentative_max_age_frames: int = Field(default=5, ge=1)
    min_score: float = 0.0
    max_range_m: float = Field(default=15.0, gt=0, description="Field of view's range, metres.")


class TrackJobParams(BaseModel):
    """Typed parameters of ``map.track``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    model: str = Field(min_length=1, max_length=128, description="Model name or 'baseline'.")
    tracker: TrackerParams = Field(default_factory=TrackerParams)


def model_measurement_sd(session: Session, run: DetectionRun) -> tuple[float, float, float] | None:
    """The validation errors recorded with the model of a detection run (the sd of x, y and
    diameter of its best epoch, metres), or None (the baseline, or a model without them)."""
    if run.model_run_id is None:
        return None
    model = session.get(ModelRun, run.model_run_id)
    sd = None if model is None else model.metrics.get("measurement_sd_m")
    if not sd:
        return None
    return (float(sd[0]), float(sd[1]), float(sd[2]))


def resolve_params(session: Session, run: DetectionRun, params: TrackerParams) -> TrackerParams:
    """``params`` with ``measurement_sd_m`` filled in: as given, else the model's validation
    errors (:func:`model_measurement_sd`), else the tracker's default."""
    if params.measurement_sd_m is not None:
        return params
    from pipeline.tracking import TrackerConfig

    sd = model_measurement_sd(session, run) or TrackerConfig().measurement_sd_m
    return params.model_copy(update={"measurement_sd_m": sd})


def _config(params: TrackerParams) -> TrackerConfig:
    from pipeline.tracking import TrackerConfig

    values = params.model_dump(exclude={"max_range_m"})
    if values["measurement_sd_m"] is None:
        values.pop("measurement_sd_m")
    try:
        return TrackerConfig(**values)
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


def camera_poses(*, data_dir: Path, sequence: Sequence) -> np.ndarray:
    """(N, 4, 4) camera-to-world poses: the refined ones when the map was fused with them."""
    store = sequence_store(data_dir, sequence)
    key = POSES_REFINED_KEY if store.exists(POSES_REFINED_KEY) else POSES_KEY
    with storage_errors():
        return np.asarray(store.read(key), dtype=np.float64)


def run_folder(data_dir: Path, sequence: Sequence, run_id: int) -> Path:
    return sequence_store(data_dir, sequence).root / "trackruns" / str(run_id) / "files"


def _detection_run(
    session: Session,
    *,
    data_dir: Path,
    sequence: Sequence,
    model: str,
    actor_id: int | None,
    executor: Executor | None,
    on_progress: ProgressCallback | None,
    job_id: int | None,
) -> DetectionRun:
    run = detection_service.latest_detection_run(
        session, sequence_id=sequence.id or 0, detector=model
    )
    if run is not None:
        return run
    return detection_service.detect(
        session, data_dir=data_dir, sequence_id=sequence.id or 0, model=model, actor_id=actor_id,
        executor=executor, on_progress=on_progress, job_id=job_id,
    )  # fmt: skip


def tracking_result(
    *,
    data_dir: Path,
    sequence: Sequence,
    run: DetectionRun,
    params: TrackerParams,
) -> TrackingResult:
    """Track a detection run (pure: nothing stored)."""
    from pipeline.tracking import FieldOfView, track_sequence

    detections = detection_service.read_detections(data_dir=data_dir, sequence=sequence, run=run)
    poses = camera_poses(data_dir=data_dir, sequence=sequence)
    if len(poses) < sequence.frame_count:
        raise InvalidInput(
            f"sequence {sequence.name!r} has {len(poses)} poses for {sequence.frame_count} frames"
        )
    c = sequence_calibration(sequence)
    try:
        fov = FieldOfView.from_intrinsics(c.fx_px, c.image_width_px, params.max_range_m)
        return track_sequence(
            detections, {i: poses[i] for i in detections}, _config(params), fov=fov
        )
    except ValueError as exc:
        raise InvalidInput(f"tracking detection run {run.id}: {exc}") from exc


def _write_files(folder: Path, sequence: Sequence, result: TrackingResult) -> None:
    from pipeline.tracking import (
        write_kitti_tracking,
        write_tree_map_csv,
        write_tree_map_geojson,
        write_tree_map_ply,
    )

    c = sequence_calibration(sequence)
    calib = calib_from_intrinsics(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m)
    folder.mkdir(parents=True, exist_ok=True)
    write_tree_map_csv(folder / "tree_map.csv", result.tree_map)
    write_tree_map_geojson(folder / "tree_map.geojson", result.tree_map)
    write_tree_map_ply(folder / "tree_map.ply", result.tree_map)
    write_kitti_tracking(
        folder / "tracks", result, calib=calib, image_wh=(c.image_width_px, c.image_height_px)
    )


def track(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    model: str,
    params: TrackerParams | None = None,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
) -> TrackRun:
    """Track the latest detection run of ``model`` (detecting first when none). Commits."""
    params = params or TrackerParams()
    sequence = get_sequence(session, sequence_id=sequence_id)
    require_frames(sequence, command="track")
    detections = _detection_run(
        session, data_dir=data_dir, sequence=sequence, model=model, actor_id=actor_id,
        executor=executor, on_progress=on_progress, job_id=job_id,
    )  # fmt: skip
    params = resolve_params(session, detections, params)
    result = tracking_result(data_dir=data_dir, sequence=sequence, run=detections, params=params)
    tree_map = result.tree_map.as_array()
    run = TrackRun(
        sequence_id=sequence_id,
        detection_run_id=detections.id,
        detector=model,
        params=params.model_dump(mode="json"),
        tree_count=len(tree_map),
        tracks_key="",
        tree_map_key="",
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(run)
    session.flush()
    run_id = run.id or 0
    run.tracks_key = track_run_key(run_id, "tracks")
    run.tree_map_key = track_run_key(run_id, "tree_map")
    store = sequence_store(data_dir, sequence)
    folder = run_folder(data_dir, sequence, run_id)
    try:
        with storage_errors():
            store.write(run.tree_map_key, tree_map)
            store.write(run.tracks_key, result.tracks_array())
        _write_files(folder, sequence, result)
    except BaseException:
        session.rollback()
        for key in (track_run_key(run_id, "tracks"), track_run_key(run_id, "tree_map")):
            store.delete(key, missing_ok=True)
        shutil.rmtree(folder.parent, ignore_errors=True)
        raise
    audit.record(
        session,
        user_id=actor_id,
        action="map.track",
        object_type="sequence",
        object_id=sequence_id,
        after={"detector": model, "detection_run_id": detections.id, "trees": len(tree_map)},
    )
    session.commit()
    session.refresh(run)
    return run


def write_outputs(*, data_dir: Path, sequence: Sequence, run: TrackRun, out_dir: Path) -> Path:
    """Copy the run's files to ``out_dir`` (``tree_map.csv``, ``.geojson``, ``tracks/``...)."""
    folder = run_folder(data_dir, sequence, run.id or 0)
    if not folder.is_dir():
        raise NotFound(f"the files of track run {run.id} are missing ({folder})")
    shutil.copytree(folder, out_dir, dirs_exist_ok=True)
    return out_dir


def list_track_runs(session: Session, *, sequence_id: int) -> list[TrackRun]:
    get_sequence(session, sequence_id=sequence_id)
    query = select(TrackRun).where(TrackRun.sequence_id == sequence_id)
    return list(session.exec(query.order_by(col(TrackRun.id))))


def tree_map_rows(*, data_dir: Path, sequence: Sequence, run: TrackRun) -> list[dict[str, Any]]:
    """The run's tree map as JSON rows (columns of ``pipeline.tracking.TREE_MAP_COLUMNS``)."""
    from pipeline.tracking import TREE_MAP_COLUMNS

    with storage_errors():
        array = np.asarray(sequence_store(data_dir, sequence).read(run.tree_map_key))
    return [dict(zip(TREE_MAP_COLUMNS, (float(v) for v in row), strict=True)) for row in array]


def get_track_run(session: Session, *, run_id: int) -> TrackRun:
    run = session.get(TrackRun, run_id)
    if run is None:
        raise NotFound(f"track run {run_id} not found")
    return run
