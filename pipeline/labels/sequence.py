"""Labels of every frame of a sequence, frame-parallel (:func:`pipeline.labels.frame.frame_labels`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.box_counts import pinhole
from pipeline.executor import Executor, ProgressCallback, SerialExecutor
from pipeline.geometry.transforms import apply, check_transform, invert
from pipeline.labels.frame import FloatArray, FrameLabel, LabelConfig, check_feet, frame_labels

__all__ = ["clusters_in_reach", "label_sequence"]


@dataclass(frozen=True)
class _FrameTask:
    index: int
    pose: FloatArray
    hulls: Mapping[int, FloatArray]
    load_frame: Callable[[int], npt.NDArray[np.floating]]
    config: LabelConfig
    camera: tuple[float | None, float | None, float | None, float | None]
    feet: Mapping[int, FloatArray]


def _run_frame(task: _FrameTask) -> tuple[FrameLabel, ...]:
    if not task.hulls:  # nothing near this frame: skip loading it
        return ()
    fx, fy, cx, cy = task.camera
    frame = task.load_frame(task.index)
    feet = {c: task.feet[c] for c in task.hulls if c in task.feet}
    return frame_labels(
        task.hulls, task.pose, frame, task.config, feet=feet, fx_px=fx, fy_px=fy, cx_px=cx,
        cy_px=cy,
    )  # fmt: skip


def clusters_in_reach(
    hulls: Mapping[int, FloatArray], poses: FloatArray, max_range_m: float
) -> list[dict[int, FloatArray]]:
    """Per pose the clusters whose box centre can be within range: a cheap, exact superset.

    Every vertex lies within ``r`` of its cluster's bounding-box centre ``p``, so each axis of the
    camera-frame box centre lies within ``r`` of ``T p``; the range is at least
    ``hypot(T p) - sqrt(2) r``.
    """
    if not hulls or math.isinf(max_range_m):
        return [dict(hulls) for _ in poses]
    ids = list(hulls)
    lo = np.array([hulls[c].min(axis=0) for c in ids])
    hi = np.array([hulls[c].max(axis=0) for c in ids])
    centres = (lo + hi) / 2
    reach = math.sqrt(2) * np.linalg.norm(hi - lo, axis=1) / 2 * (1 + 1e-9) + 1e-9
    out = []
    for pose in poses:
        local = apply(invert(pose), centres)
        keep = np.hypot(local[:, 0], local[:, 1]) - reach <= max_range_m
        out.append({c: hulls[c] for c, k in zip(ids, keep, strict=True) if k})
    return out


def label_sequence(
    hulls: Mapping[int, npt.ArrayLike],
    poses: npt.ArrayLike,
    load_frame: Callable[[int], npt.NDArray[np.floating]],
    *,
    config: LabelConfig | None = None,
    feet: Mapping[int, npt.ArrayLike] | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    fx_px: float | None = None,
    fy_px: float | None = None,
    cx_px: float | None = None,
    cy_px: float | None = None,
) -> tuple[tuple[FrameLabel, ...], ...]:
    """:func:`frame_labels` for every frame of a sequence, frame-parallel.

    Parameters
    ----------
    hulls : mapping of int to array-like of shape (M_i, 3)
        World-frame hull vertices per cluster id (:func:`prepare_clusters`).
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` per frame; frame ``k`` is ``load_frame(k)``.
    load_frame : callable of int returning an array of shape (H, W, 3) or (N, 3)
        Loads frame ``k``'s camera-frame points (NaN = no depth). Runs in the executor's workers,
        so it must be picklable for a process pool (a module-level function or
        :class:`pipeline.store.frames.StoredFrames`, its ``points`` method). Not called for a frame with no cluster within range.
    config : LabelConfig, default=LabelConfig()
    feet : mapping of int to array-like of shape (3,), optional
        World-frame feet of the clusters' trees: their boxes stand on them (:func:`frame_labels`).
    executor : Executor, default=SerialExecutor()
    on_progress : callable of (done, total), optional
        Called after each frame (see :class:`~pipeline.executor.Executor`).
    fx_px, fy_px, cx_px, cy_px : float, optional
        Pinhole intrinsics of the frames (px), for the faster, identical count of organized
        frames (see :func:`frame_labels`).

    Returns
    -------
    tuple of K tuples of FrameLabel, in frame order
    """
    config = LabelConfig() if config is None else config
    pinhole(fx_px, fy_px, cx_px, cy_px)  # validates them here rather than in every worker
    camera = (fx_px, fy_px, cx_px, cy_px)
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (K, 4, 4), got {pose_arr.shape}")
    clean: dict[int, FloatArray] = {}
    for cid, v in hulls.items():
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ValueError(f"hull of cluster {cid} must have shape (M >= 1, 3), got {arr.shape}")
        clean[int(cid)] = arr
    for k, pose in enumerate(pose_arr):
        check_transform(pose, name=f"pose of frame {k}")
    foot_of = check_feet(feet)
    near = clusters_in_reach(clean, pose_arr, config.max_range_m)
    tasks = [
        _FrameTask(k, pose, near[k], load_frame, config, camera, foot_of)
        for k, pose in enumerate(pose_arr)
    ]
    runner = SerialExecutor() if executor is None else executor
    return tuple(runner.map(_run_frame, tasks, on_progress=on_progress))
