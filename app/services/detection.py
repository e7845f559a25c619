"""Detectors run over a stored sequence: a detection run row, its rows in the array store.

Every detector (the paper's DBSCAN baseline, a registered model) goes through :func:`detect`,
which records a :class:`~app.models.DetectionRun` and writes the rows of
:data:`pipeline.detectors.base.DETECTION_COLUMNS` (camera frame of each frame, with scores) to
``detectionruns/<id>/detections``. With ``out_dir``, :func:`write_kitti_results` writes one KITTI
result file per processed frame, in the left camera's rect frame exactly as the export's labels.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import DetectionRun, ModelRun, Sequence
from app.services import audit
from app.services.errors import InvalidInput, NotFound
from app.services.exports import _calibration as sequence_calibration
from app.services.model_runs import model_detector, ready_model
from app.services.sequences import get_sequence, require_frames
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.baseline import BaselineConfig, detect_sequence
from pipeline.detectors.base import (
    TreeDetection,
    detections_from_array,
    detections_to_array,
)
from pipeline.executor import Executor
from pipeline.ground.ransac import RansacConfig
from pipeline.io.formats.kitti import calib_from_intrinsics, label_from_box, write_label_file
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import detection_run_key

BASELINE = "baseline"
_RANGE_RE = re.compile(r"^\s*(-?\d*)\s*(?::\s*(-?\d*)\s*(?::\s*(-?\d*)\s*)?)?$")


class BaselineParams(BaseModel):
    """The paper's single-frame DBSCAN baseline (RANSAC 50 iterations, otherwise the same)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ransac_iterations: int = Field(default=50, ge=1)
    ransac_distance_m: float = Field(default=0.5, gt=0)
    eps_m: float = Field(default=0.1, gt=0)
    min_samples: int = Field(default=10, ge=1)
    min_cluster_points: int = Field(default=2000, ge=1)
    max_range_m: float = Field(default=15.0, gt=0)


class BaselineJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    baseline: BaselineParams = Field(default_factory=BaselineParams)


class DetectJobParams(BaseModel):
    """Typed parameters of ``model.detect``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    model: str = Field(min_length=1, max_length=128, description="Model name or 'baseline'.")
    frames: str | None = Field(default=None, max_length=64, description="a:b:step, default all.")
    baseline: BaselineParams = Field(default_factory=BaselineParams)


def parse_frames(spec: str | None, frame_count: int) -> list[int]:
    """Frame indices of ``"a:b:step"`` (Python slice rules over ``range(frame_count)``).

    ``None`` or ``""`` is every frame; ``"7"`` is frame 7 alone. Raises :class:`InvalidInput` for
    a malformed range, a step of 0, or a range that selects no frame.
    """
    if spec is None or not spec.strip():
        return list(range(frame_count))
    match = _RANGE_RE.match(spec)
    if match is None:
        raise InvalidInput(f"frames must look like a:b:step (e.g. 0:100:5), got {spec!r}")
    a, b, step = (int(v) if v not in (None, "", "-") else None for v in match.groups())
    if ":" not in spec:
        if a is None or not 0 <= a < frame_count:
            raise InvalidInput(f"frame {spec!r} is not in 0..{frame_count - 1}")
        return [a]
    if step == 0:
        raise InvalidInput("frames: step must not be 0")
    indices = list(range(frame_count))[slice(a, b, step)]
    if not indices:
        raise InvalidInput(f"frames {spec!r} select none of the sequence's {frame_count} frames")
    return indices


def _baseline_config(params: BaselineParams) -> BaselineConfig:
    try:
        return BaselineConfig(
            ransac=RansacConfig(
                iterations=params.ransac_iterations, distance_m=params.ransac_distance_m
            ),
            eps_m=params.eps_m,
            min_samples=params.min_samples,
            min_cluster_points=params.min_cluster_points,
            max_range_m=params.max_range_m,
        )
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


def _run_baseline_frames(
    root: str,
    indices: list[int],
    params: BaselineParams,
    executor: Executor | None,
    on_progress: ProgressCallback | None,
) -> list[tuple[TreeDetection, ...]]:
    found = detect_sequence(
        StoredFrames(root).points,
        indices,
        config=_baseline_config(params),
        executor=executor,
        on_progress=on_progress,
    )
    return [
        tuple(TreeDetection.from_box(d.box, float(d.point_count)) for d in frame) for frame in found
    ]


def _run_model_frames(
    model: ModelRun,
    data_dir: Path,
    sequence: Sequence,
    indices: list[int],
    on_progress: ProgressCallback | None,
) -> list[tuple[TreeDetection, ...]]:
    c = sequence_calibration(sequence)
    detector = model_detector(
        model, data_dir=data_dir, intrinsics=(c.fx_px, c.fy_px, c.cx_px, c.cy_px)
    )
    root = str(sequence_store(data_dir, sequence).root)
    load = StoredFrames(root).points
    out: list[tuple[TreeDetection, ...]] = []
    for done, index in enumerate(indices, start=1):
        out.append(tuple(detector.detect(load(index))))
        if on_progress is not None:
            on_progress(done, len(indices))
    return out


def detect(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    model: str,
    frames: str | None = None,
    baseline: BaselineParams | None = None,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    job_id: int | None = None,
) -> DetectionRun:
    """Run ``model`` (a ready model's name, or ``"baseline"``) over frames of a sequence. Commits.

    Everything is checked before anything is stored: an unknown or unfinished model, a corrupt
    checkpoint, a bad frame range raise :class:`InvalidInput` and store nothing.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    require_frames(sequence, command="detect")
    store = sequence_store(data_dir, sequence)
    indices = parse_frames(frames, sequence.frame_count)
    root = str(store.root)
    params: dict[str, object] = {"frames": frames or ""}
    model_run: ModelRun | None = None
    with storage_errors():
        if model == BASELINE:
            bparams = baseline or BaselineParams()
            params["baseline"] = bparams.model_dump()
            kind = BASELINE
            found = _run_baseline_frames(root, indices, bparams, executor, on_progress)
        else:
            model_run = ready_model(session, name=model)
            kind = model_run.kind
            params["model_run_id"] = model_run.id
            found = _run_model_frames(model_run, data_dir, sequence, indices, on_progress)
        array = detections_to_array(indices, found)
        run = DetectionRun(
            sequence_id=sequence_id,
            model_run_id=model_run.id if model_run is not None else None,
            detector=model,
            kind=kind,
            frames=indices,
            params=params,
            array_key="",
            detection_count=len(array),
            job_id=job_id,
            created_by_id=actor_id,
        )
        session.add(run)
        session.flush()
        run.array_key = detection_run_key(run.id or 0)
        store.write(run.array_key, array)
    audit.record(
        session,
        user_id=actor_id,
        action="detect.run",
        object_type="sequence",
        object_id=sequence_id,
        after={"detector": model, "frames": len(indices), "detections": len(array)},
    )
    session.commit()
    session.refresh(run)
    return run


def run_baseline(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: BaselineParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> int:
    """The baseline over every frame (a detection run, see :func:`detect`); the detection count."""
    run = detect(
        session,
        data_dir=data_dir,
        sequence_id=sequence_id,
        model=BASELINE,
        baseline=params,
        actor_id=actor_id,
        executor=executor,
        on_progress=on_progress,
    )
    return run.detection_count


def list_detection_runs(session: Session, *, sequence_id: int) -> list[DetectionRun]:
    get_sequence(session, sequence_id=sequence_id)
    query = select(DetectionRun).where(DetectionRun.sequence_id == sequence_id)
    return list(session.exec(query.order_by(col(DetectionRun.id))))


def get_detection_run(session: Session, *, run_id: int) -> DetectionRun:
    run = session.get(DetectionRun, run_id)
    if run is None:
        raise NotFound(f"detection run {run_id} not found")
    return run


def latest_detection_run(
    session: Session, *, sequence_id: int, detector: str
) -> DetectionRun | None:
    query = (
        select(DetectionRun)
        .where(DetectionRun.sequence_id == sequence_id)
        .where(DetectionRun.detector == detector)
        .order_by(col(DetectionRun.id).desc())
    )
    return session.exec(query.limit(1)).first()


def read_detections(
    *, data_dir: Path, sequence: Sequence, run: DetectionRun
) -> dict[int, tuple[TreeDetection, ...]]:
    """Frame index -> detections of ``run``, every processed frame present (maybe empty)."""
    with storage_errors():
        array = np.asarray(sequence_store(data_dir, sequence).read(run.array_key))
    try:
        by_frame = detections_from_array(array)
    except ValueError as exc:
        raise InvalidInput(f"detection run {run.id}: {exc}") from exc
    return {int(i): by_frame.get(int(i), ()) for i in run.frames}


def write_kitti_results(
    *,
    data_dir: Path,
    sequence: Sequence,
    run: DetectionRun,
    out_dir: Path,
    on_file: Callable[[Path], None] | None = None,
) -> list[Path]:
    """``out_dir/NNNNNN.txt`` per processed frame: KITTI result lines (score as 16th field).

    Boxes go through :func:`pipeline.io.formats.kitti.label_from_box` with the sequence's calibration,
    as the export's labels do (a box whose 2-D box misses the image is left out, as there).
    """
    c = sequence_calibration(sequence)
    calib = calib_from_intrinsics(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m)
    image_wh = (c.image_width_px, c.image_height_px)
    written = []
    for index, found in read_detections(data_dir=data_dir, sequence=sequence, run=run).items():
        labels = [
            label_from_box(d.to_box(), calib, image_wh, score=d.score, upright=True) for d in found
        ]
        path = write_label_file(
            out_dir / f"{index:06d}.txt", [lab for lab in labels if lab is not None]
        )
        written.append(path)
        if on_file is not None:
            on_file(path)
    return written
