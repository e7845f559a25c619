"""Detectors run over a stored sequence; their per-frame boxes go to the array store."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session

from app.services import audit
from app.services.errors import InvalidInput
from app.services.sequences import get_sequence
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.baseline import BaselineConfig, detect_sequence, detections_to_array
from pipeline.executor import Executor
from pipeline.ground.ransac import RansacConfig
from pipeline.io.frames import StoredFrames
from pipeline.io.layout import detections_key

BASELINE = "baseline"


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
    """Detect trees frame by frame; stores ``detections/baseline``. Returns the detection count."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    store = sequence_store(data_dir, sequence)
    try:
        config = BaselineConfig(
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
    indices = list(range(sequence.frame_count))
    with storage_errors():
        found = detect_sequence(
            StoredFrames(str(store.root)).points,
            indices,
            config=config,
            executor=executor,
            on_progress=on_progress,
        )
        array = detections_to_array(indices, found)
        store.write(detections_key(BASELINE), array)
    audit.record(
        session,
        user_id=actor_id,
        action="detect.baseline",
        object_type="sequence",
        object_id=sequence_id,
        after={**params.model_dump(), "detections": len(array)},
    )
    session.commit()
    return len(array)
