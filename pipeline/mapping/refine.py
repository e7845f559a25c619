"""Pose refinement: sequential frame-to-model ICP of posed frames against a running local map.

Visual-inertial odometry drifts slowly: the estimated pose of frame ``k`` is, to a good
approximation, the true pose moved by a smooth world-frame error, ``T_odo_k = E_k @ T_true_k``.
Refinement estimates the inverse of that error as a *correction* ``C_k`` (world frame, applied on
the left), so that ``T_refined_k = C_k @ T_odo_k``:

1. Each frame's finite points within ``max_range_m`` (horizontal) are binned into ``voxel_m``
   voxels in the camera frame (weighted voxel means, the equivalent of a voxel downsampling) with
   the inverse-variance weights of stereo depth, ``(1 m / range)^4``.
2. Frame 0 anchors the map (``C_0 = I``). The map is a running voxel grid of weighted sums over
   all accepted frames so far, so a voxel is the inverse-variance mean of every observation of it
   (a map re-downsampled from its own means after each frame would weigh the newest frame as much
   as all earlier ones together, and registration errors would compound).
3. Frame ``k`` is predicted with the previous correction, ``P_k = C_{k-1} @ T_odo_k`` (the drift
   is smooth, so the previous correction is nearly right); its voxels within
   ``max_range_m - source_margin_m`` are registered from ``P_k`` with Open3D's ICP
   (point-to-plane by default) to the map voxels near ``P_k`` that hold at least two points.
4. The ICP pose is accepted when its fitness (the fraction of the registered voxels with a map
   voxel within ``max_correspondence_m``) is at least ``min_fitness`` and it moves the prediction
   little (``max_update_m``, ``max_update_deg``); the refined pose then moves from ``P_k``
   ``correction_gain`` of the way to it (camera position linearly, rotation along the geodesic),
   which averages the registration noise of successive frames while following the slow drift.
   Otherwise the frame keeps ``P_k`` and is marked rejected. A frame whose surroundings are not
   mapped (fewer than 10 map voxels near ``P_k``) is not registered either (rejected, fitness
   0), but it goes into the map with ``P_k``, starting the map there.
5. Every ``keyframe_every``-th accepted frame is added to the map with its refined pose, and the
   map is cropped to ``local_map_radius_m`` around the current camera, which bounds its memory.

Each step registers against a map made from the previous refined frames, so a registration error
is inherited by the frames after it: refinement sharpens a map only where a frame registers more
accurately than the odometry drifts between frames. On the simulator's default drift (1.6 cm RMS)
with its 640 x 360 stereo noise it does not: the refined trajectory ends 0.46 m off and the map
blurs (``benchmarks/refine.py``, docs/benchmarks.md), nor at five times that drift; one noisy stereo
frame registers 3-8x less accurately than that odometry moves between overlapping frames (measured
in docs/benchmarks.md). So it is an option, off by default, for odometries that drift much more.

The result is deterministic: frames are processed in order, and each ICP pose is rounded to
1e-9 (metres, rotation entries) so that the summation order of Open3D's threaded reductions
cannot make two runs differ. Open3D is imported on first use (it costs ~300 MB per process).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from pipeline.geometry.transforms import check_transform, invert
from pipeline.mapping.fusion import FrameLoader
from pipeline.mapping.weighted_voxels import WeightedVoxels
from pipeline.types import FloatArray, ProgressCallback

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["RefineConfig", "RefineResult", "refine_poses"]

IcpMethod = Literal["point_to_plane", "point_to_point"]

_MIN_POINTS = 10  # fewer frame or map points than this: no registration
_TARGET_MARGIN_M = 1.0  # map crop for ICP: max_range_m + this around the predicted camera
_NORMAL_NEIGHBOURS = 30
_ROUND_DECIMALS = 9
_MIN_WEIGHT_RANGE_M = 0.3
_TARGET_MIN_COUNT = 2  # map voxels with fewer observations (isolated noise) are not matched


@dataclass(frozen=True)
class RefineConfig:
    """Parameters of :func:`refine_poses`.

    Parameters
    ----------
    voxel_m : float, default=0.05
        Voxel edge of the downsampled frames and of the map, metres.
    max_correspondence_m : float, default=0.05
        ICP correspondence distance, metres (also the distance of the fitness). Small, because the
        prediction is close (the drift between frames is small) and a frame always sees surfaces the
        map does not have yet (beyond occluders, new trunk sides): with a wide gate they match
        the nearest mapped surface and pull the pose.
    iterations : int, default=30
        ICP iterations per frame, >= 1.
    method : {"point_to_plane", "point_to_point"}, default="point_to_plane"
        ICP error metric (point-to-plane uses map normals estimated within ``3 * voxel_m``).
    keyframe_every : int, default=1
        Every this-many-th frame (if accepted) is added to the map, >= 1.
    local_map_radius_m : float, default=15.0
        The map keeps points within this horizontal distance of the current camera, metres; must
        exceed ``max_range_m``.
    max_range_m : float, default=8.0
        Frame points farther than this from the camera, measured in the horizontal plane, are
        ignored (stereo noise grows with the square of range), metres.
    min_fitness : float, default=0.3
        ICP results with a smaller fitness are rejected, in [0, 1].
    max_update_m : float, default=0.3
        ICP results that move the predicted camera farther than this are rejected, metres.
    max_update_deg : float, default=5.0
        ICP results that rotate the prediction by more than this are rejected, degrees.
    source_margin_m : float, default=1.0
        Only frame points within ``max_range_m - source_margin_m`` (horizontal) are registered;
        all within ``max_range_m`` go into the map. Points beyond the edge of the map (the range
        limit of the earlier frames) would match that edge and pull the pose back towards the
        earlier frames. In [0, max_range_m), metres.
    correction_gain : float, default=1.0
        Fraction of the way from the prediction to an accepted ICP pose that the refined pose
        moves, in (0, 1]; 1 takes the ICP pose. Smaller values average the registration noise
        of about ``2 / gain`` frames, and lag a drift that changes faster than that.
    """

    voxel_m: float = 0.05
    max_correspondence_m: float = 0.05
    iterations: int = 30
    method: IcpMethod = "point_to_plane"
    keyframe_every: int = 1
    local_map_radius_m: float = 15.0
    max_range_m: float = 8.0
    min_fitness: float = 0.3
    max_update_m: float = 0.3
    max_update_deg: float = 5.0
    source_margin_m: float = 1.0
    correction_gain: float = 1.0

    def __post_init__(self) -> None:
        positive = ("voxel_m", "max_correspondence_m", "local_map_radius_m", "max_range_m",
                    "max_update_m", "max_update_deg")  # fmt: skip
        for name in positive:
            _check_number(name, getattr(self, name), low=0.0, low_open=True)
        for name in ("iterations", "keyframe_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.method not in ("point_to_plane", "point_to_point"):
            raise ValueError(
                f"method must be 'point_to_plane' or 'point_to_point', got {self.method!r}"
            )
        _check_number("min_fitness", self.min_fitness, low=0.0, high=1.0)
        _check_number("correction_gain", self.correction_gain, low=0.0, high=1.0, low_open=True)
        _check_number("source_margin_m", self.source_margin_m, low=0.0)
        if self.source_margin_m >= self.max_range_m:
            raise ValueError(
                f"source_margin_m must be in [0, max_range_m = {self.max_range_m}), "
                f"got {self.source_margin_m}"
            )
        if self.local_map_radius_m <= self.max_range_m:
            raise ValueError(
                f"local_map_radius_m ({self.local_map_radius_m}) must exceed max_range_m "
                f"({self.max_range_m})"
            )


def _check_number(
    name: str, value: object, *, low: float, high: float = math.inf, low_open: bool = False
) -> None:
    """A finite real ``value`` in ``[low, high]`` (``(low, high]`` with ``low_open``)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < low or (low_open and value == low) or value > high:
        bounds = f"{'(' if low_open else '['}{low:g}, {high:g}]"
        raise ValueError(f"{name} must be in {bounds}, got {value}")


@dataclass(frozen=True, eq=False)
class RefineResult:
    """Refined poses and the per-frame registration record.

    Attributes
    ----------
    poses : ndarray of shape (N, 4, 4), float64
        Refined camera-to-world poses.
    corrections : ndarray of shape (N, 4, 4), float64
        World-frame corrections, ``poses[k] = corrections[k] @ odometry[k]`` (``corrections[0]``
        is the identity).
    fitness : ndarray of shape (N,), float64
        ICP fitness of each frame (fraction of its points with a map point within
        ``max_correspondence_m``); NaN for frame 0, which is not registered.
    rmse : ndarray of shape (N,), float64
        ICP inlier RMSE, metres; NaN for frame 0 and for frames without correspondences.
    rejected : ndarray of shape (N,), bool
        Frames whose ICP result was rejected (they keep the prediction).
    """

    poses: FloatArray
    corrections: FloatArray
    fitness: FloatArray
    rmse: FloatArray
    rejected: npt.NDArray[np.bool_]

    @property
    def mean_fitness(self) -> float | None:
        """Mean fitness over the registered frames (1 .. N-1); None for a single frame."""
        registered = self.fitness[1:]
        return float(np.mean(registered)) if len(registered) else None


def refine_poses(
    load: FrameLoader,
    poses: npt.ArrayLike,
    config: RefineConfig | None = None,
    on_progress: ProgressCallback | None = None,
) -> RefineResult:
    """Refine drifted camera poses by sequential frame-to-model ICP (module docstring).

    Parameters
    ----------
    load : callable (index) -> (points, colors)
        Loads frame ``index`` (camera-frame points, float32 ``(..., 3)``, NaN where no depth;
        colours are ignored), as for :func:`~pipeline.mapping.fusion.fuse_frames`.
    poses : array-like of shape (N, 4, 4)
        Odometry camera-to-world poses, N >= 1.
    config : RefineConfig, optional
    on_progress : callable (done, total), optional
        Called after each frame.

    Returns
    -------
    RefineResult

    Raises
    ------
    ValueError
        Poses of the wrong shape, non-finite, or not rigid transforms, or frame points not of
        shape ``(..., 3)`` (naming the frame).
    """
    cfg = config or RefineConfig()
    odometry = _check_poses(poses)
    n = len(odometry)
    refined = odometry.copy()
    corrections = np.tile(np.eye(4), (n, 1, 1))
    fitness = np.full(n, np.nan)
    rmse = np.full(n, np.nan)
    rejected = np.zeros(n, dtype=bool)

    frame = _frame_voxels(load(0), 0, cfg)
    world_map = frame.transformed(odometry[0], cfg.voxel_m)
    if on_progress is not None:
        on_progress(1, n)
    for k in range(1, n):
        prediction = corrections[k - 1] @ odometry[k]
        frame = _frame_voxels(load(k), k, cfg)
        source = frame.means[
            np.hypot(frame.means[:, 0], frame.means[:, 1]) <= cfg.max_range_m - cfg.source_margin_m
        ]
        near = _near(world_map.means, prediction[:3, 3], cfg.max_range_m + _TARGET_MARGIN_M)
        target = world_map.means[near & (world_map.counts >= _TARGET_MIN_COUNT)]
        pose = prediction
        accepted = False
        fitness[k] = 0.0
        if len(source) >= _MIN_POINTS and len(target) >= _MIN_POINTS:
            candidate, fitness[k], rmse[k] = _register(source, target, prediction, cfg)
            accepted = fitness[k] >= cfg.min_fitness and _small_update(candidate, prediction, cfg)
            if accepted:
                pose = _towards(prediction, candidate, cfg.correction_gain)
        rejected[k] = not accepted
        refined[k] = pose
        corrections[k] = pose @ invert(odometry[k])
        unmapped = len(target) < _MIN_POINTS
        if (accepted and k % cfg.keyframe_every == 0) or unmapped:
            world_map = world_map.merged(frame.transformed(pose, cfg.voxel_m))
        world_map = world_map.selected(_near(world_map.means, pose[:3, 3], cfg.local_map_radius_m))
        if on_progress is not None:
            on_progress(k + 1, n)
    return RefineResult(
        poses=refined, corrections=corrections, fitness=fitness, rmse=rmse, rejected=rejected
    )


def _check_poses(poses: npt.ArrayLike) -> FloatArray:
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4) or len(arr) == 0:
        raise ValueError(f"poses must have shape (N, 4, 4) with N >= 1, got {arr.shape}")
    for k, pose in enumerate(arr):
        check_transform(pose, name=f"poses[{k}]", atol=1e-4)
    return arr


def _frame_voxels(
    frame: tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8] | None],
    index: int,
    cfg: RefineConfig,
) -> WeightedVoxels:
    """The frame's finite points within ``max_range_m`` (horizontal), binned in the camera
    frame with inverse-variance weights ``(1 m / range)^4`` (stereo depth variance grows with
    the fourth power of range)."""
    pts = np.asarray(frame[0])
    if pts.ndim < 2 or pts.shape[-1] != 3:
        raise ValueError(f"frame {index}: points must have shape (..., 3), got {pts.shape}")
    pts = pts.reshape(-1, 3)
    keep = np.all(np.isfinite(pts), axis=1)
    keep &= np.hypot(pts[:, 0], pts[:, 1]) <= cfg.max_range_m
    kept: FloatArray = pts[keep].astype(np.float64)
    rng = np.maximum(np.linalg.norm(kept, axis=1), _MIN_WEIGHT_RANGE_M)
    return WeightedVoxels.of(kept, rng**-4, np.ones(len(kept)), cfg.voxel_m)


def _register(
    source: FloatArray, target: FloatArray, prediction: FloatArray, cfg: RefineConfig
) -> tuple[FloatArray, float, float]:
    """Open3D ICP of ``source`` (camera frame) to ``target`` (world) from ``prediction``."""
    import open3d as o3d  # imported here: it costs ~300 MB in every process that loads it

    source_cloud, target_cloud = _cloud(source), _cloud(target)
    estimation: (
        o3d.pipelines.registration.TransformationEstimationPointToPlane
        | o3d.pipelines.registration.TransformationEstimationPointToPoint
    )
    if cfg.method == "point_to_plane":
        target_cloud.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(
                radius=3.0 * cfg.voxel_m, max_nn=_NORMAL_NEIGHBOURS
            )
        )
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPlane()
    else:
        estimation = o3d.pipelines.registration.TransformationEstimationPointToPoint()
    criteria = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=cfg.iterations)
    result = o3d.pipelines.registration.registration_icp(
        source_cloud, target_cloud, cfg.max_correspondence_m, prediction, estimation, criteria
    )
    transform: FloatArray = np.asarray(result.transformation, dtype=np.float64)
    candidate = _rigid(np.round(transform, _ROUND_DECIMALS))
    fitness = round(float(result.fitness), _ROUND_DECIMALS)
    rmse = (
        round(float(result.inlier_rmse), _ROUND_DECIMALS)
        if len(result.correspondence_set)
        else math.nan
    )
    return candidate, fitness, rmse


def _cloud(points: FloatArray) -> o3d.geometry.PointCloud:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return cloud


def _near(points: FloatArray, centre: FloatArray, radius_m: float) -> npt.NDArray[np.bool_]:
    """Which points lie within ``radius_m`` of ``centre`` in the horizontal plane."""
    d = points[:, :2] - centre[:2]
    return np.einsum("ij,ij->i", d, d) <= radius_m * radius_m


def _rigid(transform: FloatArray) -> FloatArray:
    """Re-orthonormalise the rotation part (the nearest rotation, by SVD)."""
    out = transform.copy()
    u, _, vt = np.linalg.svd(transform[:3, :3])
    if np.linalg.det(u @ vt) < 0:
        u[:, -1] = -u[:, -1]
    out[:3, :3] = u @ vt
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def _towards(prediction: FloatArray, candidate: FloatArray, gain: float) -> FloatArray:
    """The pose ``gain`` of the way from ``prediction`` to ``candidate``: camera position
    linearly, rotation along the geodesic (``gain = 1``: ``candidate`` itself)."""
    if gain == 1.0:
        return candidate
    out = candidate.copy()
    turn = Rotation.from_matrix(candidate[:3, :3] @ prediction[:3, :3].T).as_rotvec()
    out[:3, :3] = Rotation.from_rotvec(gain * turn).as_matrix() @ prediction[:3, :3]
    out[:3, 3] = prediction[:3, 3] + gain * (candidate[:3, 3] - prediction[:3, 3])
    return out


def _small_update(candidate: FloatArray, prediction: FloatArray, cfg: RefineConfig) -> bool:
    """Whether ``candidate`` moves the predicted camera and turns it little enough."""
    moved = float(np.linalg.norm(candidate[:3, 3] - prediction[:3, 3]))
    turn = candidate[:3, :3] @ prediction[:3, :3].T
    cos_angle = (float(np.trace(turn)) - 1.0) / 2.0
    angle_deg = math.degrees(math.acos(min(1.0, max(-1.0, cos_angle))))
    return moved <= cfg.max_update_m and angle_deg <= cfg.max_update_deg
