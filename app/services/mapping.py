"""Build a sequence's global map from its posed frames (or take a provided ``map.ply``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session

from app.models import Sequence, utcnow
from app.services import audit
from app.services.errors import InvalidInput
from app.services.sequences import get_sequence
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.executor import Executor
from pipeline.io.frames import StoredFrames
from pipeline.io.layout import MAP_COLORS_KEY, MAP_POINTS_KEY, POSES_KEY
from pipeline.io.pointfiles import read_map_ply
from pipeline.mapping.fusion import FusionConfig, fuse_frames

MAP_FILES = ("map.ply", "map.obj")


class FuseParams(BaseModel):
    """Typed parameters of ``map.fuse`` (see ``pipeline.mapping.fusion.FusionConfig``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_m: float = Field(default=0.02, gt=0, le=1.0)
    max_range_m: float = Field(default=10.0, gt=0, le=100.0)
    min_range_m: float = Field(default=0.3, ge=0)
    min_observations: int = Field(default=2, ge=1)
    weighting: str = Field(default="inverse_variance", pattern="^(uniform|inverse_variance)$")
    use_provided_map: bool = Field(
        default=False, description="Take map.ply (or the paper code's map.obj) from the source."
    )


def fuse_sequence(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: FuseParams,
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> Sequence:
    """Write ``map/points`` (and colours) for the sequence and record the parameters. Commits."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    store = sequence_store(data_dir, sequence)
    with storage_errors():
        if params.use_provided_map:
            points, colors = _provided_map(Path(sequence.source))
            used: dict[str, Any] = {"source": "provided"}
        else:
            try:
                config = FusionConfig(
                    voxel_m=params.voxel_m,
                    max_range_m=params.max_range_m,
                    min_range_m=params.min_range_m,
                    min_observations=params.min_observations,
                    weighting=params.weighting,  # type: ignore[arg-type]
                )
            except ValueError as exc:
                raise InvalidInput(str(exc)) from exc
            poses = np.asarray(store.read(POSES_KEY))
            fused = fuse_frames(
                StoredFrames(str(store.root)),
                poses,
                config=config,
                executor=executor,
                on_progress=on_progress,
            )
            points, colors = fused.points, fused.colors
            used = {"source": "fused", "frames_used": fused.frames_used}
        if len(points) < 3:
            raise InvalidInput(
                f"the map of {sequence.name!r} has {len(points)} points; check the range limits"
            )
        info = store.write(MAP_POINTS_KEY, np.ascontiguousarray(points, dtype=np.float32))
        if colors is not None:
            store.write(MAP_COLORS_KEY, np.ascontiguousarray(colors, dtype=np.uint8))
        else:
            store.delete(MAP_COLORS_KEY, missing_ok=True)
    before = {"map_point_count": sequence.map_point_count, "map_params": sequence.map_params}
    sequence.map_point_count = len(points)
    sequence.map_params = {**params.model_dump(), **used, "sha256": info.sha256}
    sequence.updated_at = utcnow()
    session.add(sequence)
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.fuse",
        object_type="sequence",
        object_id=sequence.id,
        before=before,
        after={"map_point_count": sequence.map_point_count, "map_params": sequence.map_params},
    )
    session.commit()
    session.refresh(sequence)
    return sequence


def _provided_map(source: Path) -> tuple[np.ndarray, np.ndarray | None]:
    for name in MAP_FILES:
        path = source / name
        if path.is_file():
            try:
                return read_map_ply(path)
            except ValueError as exc:
                raise InvalidInput(str(exc)) from exc
    raise InvalidInput(f"{source}: no provided map ({' or '.join(MAP_FILES)})")


class FuseJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    fuse: FuseParams = Field(default_factory=FuseParams)
