"""Far discovery as one stage: the long-range map of the frames, its ground, the trees not yet known.

:func:`find_far_trees` runs :func:`pipeline.mapping.far.far_map` over the frames, models the ground
of that map with the terrain model (:func:`pipeline.ground.terrain.terrain_ground`: it follows the
ground to 15 m, where a plane fitted near the walk would drift) and runs
:func:`pipeline.cluster.far.discover_far_trees` with the known trees (the fused map's clusters)
left out. :func:`far_tree_hulls` and :func:`far_tree_feet` turn the result into the inputs of
:func:`pipeline.labels.label_sequence`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.cluster.far import FarCamera, FarConfig, FarTree, cylinder_hull, discover_far_trees
from pipeline.executor import Executor
from pipeline.ground.terrain import TerrainConfig, terrain_ground
from pipeline.mapping.far import FarMapConfig, PointLoader, far_map
from pipeline.types import FloatArray, ProgressCallback

__all__ = ["FarResult", "far_tree_feet", "far_tree_hulls", "find_far_trees"]


@dataclass(frozen=True, eq=False)
class FarResult:
    """What :func:`find_far_trees` found.

    Attributes
    ----------
    trees : tuple of FarTree
        The trees beyond the known ones, strongest evidence first.
    map_voxels : int
        Voxels of the long-range map.
    frames_used : int
        Frames that contributed to it.
    """

    trees: tuple[FarTree, ...]
    map_voxels: int
    frames_used: int


def find_far_trees(
    load: PointLoader,
    poses: npt.ArrayLike,
    camera: FarCamera,
    *,
    known_xy: npt.ArrayLike | None = None,
    known_radius_m: npt.ArrayLike | None = None,
    config: FarConfig | None = None,
    voxel_m: float = 0.05,
    terrain: TerrainConfig | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> FarResult:
    """The trees the frames show to ``config.max_range_m`` that are not among the known ones.

    Parameters
    ----------
    load : callable of int returning an array of shape (H, W, 3) or (N, 3)
        Frame ``k``'s camera-frame points (NaN = no depth); must pickle for a process pool.
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` per frame.
    camera : FarCamera
        The frames' pinhole camera and stereo noise.
    known_xy, known_radius_m : array-like of shape (J, 2) and (J,), optional
        Trunk centres and radii (m) of the trees already known.
    config : FarConfig, default=FarConfig()
    voxel_m : float, default=0.05
        Voxel edge of the long-range map, metres.
    terrain : TerrainConfig, default=TerrainConfig()
        Ground model of the long-range map.
    executor : Executor, optional
    on_progress : callable of (done, total), optional
        Progress of the pass over the frames.
    """
    cfg = config or FarConfig()
    map_config = FarMapConfig(
        fx_px=camera.fx_px, max_range_m=cfg.max_range_m, voxel_m=voxel_m,
        stereo_noise_px=camera.stereo_noise_px, stereo_baseline_m=camera.stereo_baseline_m,
    )  # fmt: skip
    far = far_map(load, poses, map_config, executor=executor, on_progress=on_progress)
    if len(far.points) < 3:
        return FarResult((), len(far.points), far.frames_used)
    ground = terrain_ground(far.points, terrain or TerrainConfig())
    trees = discover_far_trees(
        far, ground.height_at, poses, camera, known_xy=known_xy, known_radius_m=known_radius_m,
        config=cfg,
    )  # fmt: skip
    return FarResult(trees, len(far.points), far.frames_used)


def far_tree_hulls(trees: Sequence[FarTree], first_id: int) -> dict[int, FloatArray]:
    """Cluster id (``first_id``, ``first_id + 1``, ...) -> cylinder hull of each far tree."""
    return {
        first_id + i: cylinder_hull(t.centre_xy, t.diameter_m, t.base_z_m, t.top_z_m)
        for i, t in enumerate(trees)
    }


def far_tree_feet(trees: Sequence[FarTree], first_id: int) -> dict[int, FloatArray]:
    """Cluster id -> world foot (trunk centre at the ground height) of each far tree."""
    return {
        first_id + i: np.array([t.centre_xy[0], t.centre_xy[1], t.base_z_m])
        for i, t in enumerate(trees)
    }
