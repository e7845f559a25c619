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
from app.services.sequences import get_sequence, is_map_only, require_frames
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.executor import Executor
from pipeline.io.formats.map_cloud import PROVIDED_COLORS_KEY, PROVIDED_POINTS_KEY
from pipeline.io.formats.pointfiles import read_map_ply
from pipeline.mapping.fusion import FusionConfig, fuse_frames
from pipeline.mapping.refine import RefineConfig, refine_poses
from pipeline.store.arraystore import ArrayStore
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import MAP_COLORS_KEY, MAP_POINTS_KEY, POSES_KEY, POSES_REFINED_KEY

MAP_FILES = ("map.ply", "map.obj")


_REFINE = RefineConfig()


class RefineParams(BaseModel):
    """Typed parameters of the pose refinement of ``map.fuse`` (``refine_poses``).

    Each field is the :class:`~pipeline.mapping.refine.RefineConfig` field of the same name, with
    its default; the remaining ``RefineConfig`` fields keep their defaults.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_m: float = Field(default=_REFINE.voxel_m, gt=0, le=1.0, description="metres")
    max_correspondence_m: float = Field(
        default=_REFINE.max_correspondence_m, gt=0, le=2.0, description="metres"
    )
    iterations: int = Field(default=_REFINE.iterations, ge=1, le=1000)
    max_range_m: float = Field(default=_REFINE.max_range_m, gt=0, le=100.0, description="metres")
    local_map_radius_m: float = Field(
        default=_REFINE.local_map_radius_m, gt=0, le=200.0, description="metres"
    )
    min_fitness: float = Field(default=_REFINE.min_fitness, ge=0, le=1)
    max_update_m: float = Field(default=_REFINE.max_update_m, gt=0, description="metres")
    max_update_deg: float = Field(default=_REFINE.max_update_deg, gt=0, le=180.0)
    correction_gain: float = Field(default=_REFINE.correction_gain, gt=0, le=1)

    def config(self) -> RefineConfig:
        """The :class:`RefineConfig`; raises :class:`InvalidInput` for inconsistent values
        (e.g. ``local_map_radius_m`` not above ``max_range_m``)."""
        try:
            return RefineConfig(**self.model_dump())
        except ValueError as exc:
            raise InvalidInput(f"refine: {exc}") from exc


class FuseParams(BaseModel):
    """Typed parameters of ``map.fuse`` (see ``pipeline.mapping.fusion.FusionConfig``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    voxel_m: float = Field(default=0.015, gt=0, le=1.0)
    max_range_m: float = Field(default=4.5, gt=0, le=100.0)
    min_range_m: float = Field(default=0.3, ge=0)
    min_observations: int = Field(default=2, ge=1)
    weighting: str = Field(default="inverse_variance", pattern="^(uniform|inverse_variance)$")
    use_provided_map: bool = Field(
        default=False, description="Take map.ply (or the paper code's map.obj) from the source."
    )
    refine_poses: bool = Field(
        default=False,
        description="Refine the stored poses by ICP against a running map before fusing "
        "(stored as trajectory/poses_refined; see pipeline.mapping.refine).",
    )
    refine: RefineParams = Field(
        default_factory=RefineParams, description="Parameters of the refinement (refine_poses)."
    )


def fusion_config(params: FuseParams) -> FusionConfig:
    """The :class:`FusionConfig` that :func:`fuse_sequence` fuses with; raises
    :class:`InvalidInput` for values ``FusionConfig`` rejects."""
    try:
        return FusionConfig(
            voxel_m=params.voxel_m,
            max_range_m=params.max_range_m,
            min_range_m=params.min_range_m,
            min_observations=params.min_observations,
            weighting=params.weighting,  # type: ignore[arg-type]
        )
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc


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
    """Write ``map/points`` (and colours) for the sequence and record the parameters. Commits.

    With ``params.refine_poses`` the stored poses are first refined
    (:func:`~pipeline.mapping.refine.refine_poses` with ``params.refine``), written as
    ``trajectory/poses_refined`` (``trajectory/poses`` stays as it was) and used for the fusion;
    ``map_params`` then records ``"refined": true``, the mean ICP fitness and the rejected frames
    besides the parameters. Without it a stale ``trajectory/poses_refined`` is deleted.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    if is_map_only(sequence):
        raise InvalidInput(
            f"{sequence.name!r} is a map-only recording: its map is the ingested cloud, there are "
            "no camera frames to fuse; cluster it directly"
        )
    require_frames(sequence, command="fuse")
    if params.refine_poses and params.use_provided_map:
        raise InvalidInput("refine_poses needs the frames; it cannot be used with use_provided_map")
    store = sequence_store(data_dir, sequence)
    refined_poses: np.ndarray | None = None
    with storage_errors():
        has_provided = store.exists(PROVIDED_POINTS_KEY)
        if params.use_provided_map:
            points, colors = _provided_map(store, Path(sequence.source))
            used: dict[str, Any] = {"source": "provided"}
        else:
            config = fusion_config(params)
            refine_config = params.refine.config() if params.refine_poses else None
            poses = np.asarray(store.read(POSES_KEY))
            frames = StoredFrames(str(store.root))
            refined: dict[str, Any] = {}
            fuse_progress = on_progress
            if refine_config is not None:
                # One monotonic count over both passes: refinement frames, then fusion frames.
                refine_progress, fuse_progress = _two_pass_progress(on_progress)
                try:
                    result = refine_poses(frames, poses, refine_config, on_progress=refine_progress)
                except ValueError as exc:
                    raise InvalidInput(f"pose refinement: {exc}") from exc
                poses = result.poses
                refined_poses = poses
                refined = {
                    "refined": True,
                    "refine_mean_fitness": result.mean_fitness,
                    "refine_rejected_frames": int(result.rejected.sum()),
                }
            fused = fuse_frames(
                frames,
                poses,
                config=config,
                executor=executor,
                on_progress=fuse_progress,
            )
            points, colors = fused.points, fused.colors
            used = {"source": "fused", "frames_used": fused.frames_used, **refined}
        if len(points) < 3:
            hint = "check the range limits"
            if has_provided and not params.use_provided_map:
                hint = (
                    "the recording has its own map (map.ply): use it with "
                    f"`arborist fuse {sequence.name} --provided`, or check the range limits"
                )
            raise InvalidInput(f"the map of {sequence.name!r} has {len(points)} points; {hint}")
        info = store.write(MAP_POINTS_KEY, np.ascontiguousarray(points, dtype=np.float32))
        if colors is not None:
            store.write(MAP_COLORS_KEY, np.ascontiguousarray(colors, dtype=np.uint8))
        else:
            store.delete(MAP_COLORS_KEY, missing_ok=True)
        # Written only once the map is: a failed fusion leaves the earlier map and poses as they were.
        if refined_poses is not None:
            store.write(POSES_REFINED_KEY, np.ascontiguousarray(refined_poses, dtype=np.float64))
        else:
            store.delete(POSES_REFINED_KEY, missing_ok=True)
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


def _two_pass_progress(
    on_progress: ProgressCallback | None,
) -> tuple[ProgressCallback | None, ProgressCallback | None]:
    """Callbacks of a first and a second pass over the same frames, reported as one count."""
    if on_progress is None:
        return None, None
    report = on_progress

    def first(done: int, total: int) -> None:
        report(done, 2 * total)

    def second(done: int, total: int) -> None:
        report(total + done, 2 * total)

    return first, second


def _provided_map(store: ArrayStore, source: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """The provided map copied into the store at ingest; sequences ingested before maps were
    copied read it from the recording's folder (``source``), as they always did."""
    if store.exists(PROVIDED_POINTS_KEY):
        points = np.asarray(store.read(PROVIDED_POINTS_KEY))
        colors = store.read(PROVIDED_COLORS_KEY) if store.exists(PROVIDED_COLORS_KEY) else None
        return points, None if colors is None else np.asarray(colors)
    for name in MAP_FILES:
        path = source / name
        if path.is_file():
            try:
                return read_map_ply(path)
            except ValueError as exc:
                raise InvalidInput(str(exc)) from exc
    raise InvalidInput(
        f"no provided map ({' or '.join(MAP_FILES)}): none was stored at ingest and {source} "
        "holds none"
    )


class FuseJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    fuse: FuseParams = Field(default_factory=FuseParams)
