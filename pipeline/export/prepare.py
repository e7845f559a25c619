"""Labels and sparse scans of a stored sequence in one pass per frame (the export's inputs).

:func:`pipeline.labels.label_sequence` reads every frame to count its points inside the boxes, and
:class:`pipeline.sparsify.StoredFrameSparsifier` reads every frame again (with its colours) to
write ``sparse/NNNNNN.points``. :func:`label_and_sparsify` does both from one read of each frame:
its points and colours are read and SHA-256-verified once, labelled with
:func:`pipeline.labels.frame_labels`, sparsified with :func:`pipeline.sparsify.sparsify` and the
sparse scan written, frame-parallel through an :class:`~pipeline.executor.Executor`.

The results are those of the two separate passes: the same labels (the same boxes, counts and
order as :func:`~pipeline.labels.label_sequence` with the same arguments) and the same sparse
files (byte for byte). Unlike ``label_sequence``, a frame without any cluster in range is still
read (for its sparse scan).

Read-ahead. Each frame's task first asks the kernel (``posix_fadvise(WILLNEED)``, where the
platform has it) to start reading the files of the frame :data:`PREFETCH_FRAMES` ahead, so that
the disk works while the workers compute: a long sequence does not fit in the page cache, and its
frames are read from disk once.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, ProgressCallback, SerialExecutor
from pipeline.geometry.transforms import apply, check_transform, invert
from pipeline.io.arraystore import ArrayStore
from pipeline.io.layout import frame_key
from pipeline.labels import FrameLabel, LabelConfig, frame_labels
from pipeline.sparsify import SparsifyConfig, sparsify

__all__ = ["PREFETCH_FRAMES", "FramePrepared", "PinholeCamera", "label_and_sparsify"]

FloatArray = npt.NDArray[np.float64]

#: How many frames ahead a frame's task asks the kernel to read (about 14 MB a 720p frame).
PREFETCH_FRAMES = 4


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics (px) of the frames, each optional, and the image width (px)."""

    fx_px: float | None = None
    fy_px: float | None = None
    cx_px: float | None = None
    cy_px: float | None = None
    image_width_px: int | None = None


@dataclass(frozen=True)
class FramePrepared:
    """What one frame's pass produced: its labels and the size of its sparse scan."""

    labels: tuple[FrameLabel, ...]
    sparse_points: int


@dataclass(frozen=True)
class _FrameTask:
    store_root: str
    index: int
    pose: FloatArray
    hulls: Mapping[int, FloatArray]  # only the clusters that can be in range of this frame
    label_config: LabelConfig
    sparsify_config: SparsifyConfig
    camera: PinholeCamera
    prefetch: int | None = None  # a later frame whose files to read ahead


def _read_ahead(store: ArrayStore, index: int) -> None:
    """Ask the kernel to start reading frame ``index``'s files (a hint; errors are ignored)."""
    advise = getattr(os, "posix_fadvise", None)
    if advise is None:
        return
    for part in ("points", "colors"):
        try:
            fd = os.open(store.path(frame_key("frames", index, part)), os.O_RDONLY)
        except OSError:
            continue
        try:
            advise(fd, 0, 0, os.POSIX_FADV_WILLNEED)
        except OSError:
            pass
        finally:
            os.close(fd)


def _prepare_frame(task: _FrameTask) -> FramePrepared:
    """Read and verify frame ``task.index`` once; label it; write its sparse scan."""
    store = ArrayStore(task.store_root)
    if task.prefetch is not None:
        _read_ahead(store, task.prefetch)
    points = np.asarray(store.read(frame_key("frames", task.index, "points")))
    colors_key = frame_key("frames", task.index, "colors")
    colors = np.asarray(store.read(colors_key)) if store.exists(colors_key) else None
    cam = task.camera
    labels: tuple[FrameLabel, ...] = ()
    if task.hulls:
        labels = frame_labels(
            task.hulls, task.pose, points, task.label_config,
            fx_px=cam.fx_px, fy_px=cam.fy_px, cx_px=cam.cx_px, cy_px=cam.cy_px,
        )  # fmt: skip
    sparse = sparsify(
        points, config=task.sparsify_config, colors=colors,
        fx_px=cam.fx_px, image_width_px=cam.image_width_px,
        cx_px=cam.cx_px, cy_px=cam.cy_px, fy_px=cam.fy_px,
    )  # fmt: skip
    store.write_frame(task.index, sparse, kind="sparse")
    return FramePrepared(labels, len(sparse))


def _check_camera(camera: PinholeCamera, labels: LabelConfig, scan: SparsifyConfig) -> None:
    """Raise the ValueError a frame would raise for bad intrinsics, before any frame is read."""
    empty = np.zeros((0, 3), dtype=np.float32)
    c = camera
    frame_labels({}, np.eye(4), empty, labels, fx_px=c.fx_px, fy_px=c.fy_px, cx_px=c.cx_px,
                 cy_px=c.cy_px)  # fmt: skip
    sparsify(empty, config=scan, fx_px=c.fx_px, image_width_px=c.image_width_px, cx_px=c.cx_px,
             cy_px=c.cy_px, fy_px=c.fy_px)  # fmt: skip


def _in_range(
    hulls: Mapping[int, FloatArray], poses: FloatArray, max_range_m: float
) -> list[dict[int, FloatArray]]:
    """Per pose the clusters whose camera-frame box centre can be within range (a superset).

    Every vertex lies within ``r`` (half the diagonal of the cluster's world bounding box) of that
    box's centre ``p``, so each axis of the camera-frame box centre lies within ``r`` of
    ``T p`` and its horizontal range is at least ``hypot(T p) - sqrt(2) r``. Only a cheap
    pre-filter: :func:`~pipeline.labels.frame_labels` applies the exact range test.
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


def label_and_sparsify(
    store_root: str,
    hulls: Mapping[int, npt.ArrayLike],
    poses: npt.ArrayLike,
    *,
    label_config: LabelConfig | None = None,
    sparsify_config: SparsifyConfig | None = None,
    camera: PinholeCamera | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> tuple[FramePrepared, ...]:
    """Label every stored frame and write its sparse scan, reading each frame once.

    Parameters
    ----------
    store_root : str
        Root of the sequence's :class:`~pipeline.io.arraystore.ArrayStore`; frame ``k`` is
        ``frames/NNNNNN.points`` (and its colours, when stored, the sparse intensity).
    hulls : mapping of int to array-like of shape (M_i, 3)
        World-frame hull vertices per cluster id (:func:`pipeline.labels.prepare_clusters`).
    poses : array-like of shape (K, 4, 4)
        ``T_world_camera`` of frames ``0 .. K-1``.
    label_config : LabelConfig, default=LabelConfig()
    sparsify_config : SparsifyConfig, default=SparsifyConfig()
    camera : PinholeCamera, optional
        As given to :func:`~pipeline.labels.label_sequence` (``fx``, ``fy``, ``cx``, ``cy``) and to
        :class:`~pipeline.sparsify.StoredFrameSparsifier` (those and the image width).
    executor : Executor, default=SerialExecutor()
        Runs the frames (frame-parallel).
    on_progress : callable of (done, total), optional
        Called after each frame (see :class:`~pipeline.executor.Executor`).

    Returns
    -------
    tuple of K FramePrepared, in frame order
        ``labels`` equal :func:`~pipeline.labels.label_sequence`'s for the frame; ``sparse/``
        then holds what :class:`~pipeline.sparsify.StoredFrameSparsifier` writes.

    Raises
    ------
    ValueError
        Bad poses, hulls or intrinsics (before any frame is read), or a frame that fails its checks
        (:class:`~pipeline.io.records.ArrayIntegrityError`); ``FileNotFoundError`` for a missing
        frame. Sparse scans of the frames done before the error stay written.
    """
    label_config = LabelConfig() if label_config is None else label_config
    sparsify_config = SparsifyConfig() if sparsify_config is None else sparsify_config
    camera = PinholeCamera() if camera is None else camera
    _check_camera(camera, label_config, sparsify_config)
    pose_arr = np.asarray(poses, dtype=np.float64)
    if pose_arr.ndim != 3 or pose_arr.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (K, 4, 4), got {pose_arr.shape}")
    for k, pose in enumerate(pose_arr):
        check_transform(pose, name=f"pose of frame {k}")
    clean: dict[int, FloatArray] = {}
    for cid, v in hulls.items():
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ValueError(f"hull of cluster {cid} must have shape (M >= 1, 3), got {arr.shape}")
        clean[int(cid)] = arr
    near = _in_range(clean, pose_arr, label_config.max_range_m)
    n = len(pose_arr)
    ahead = [k + PREFETCH_FRAMES if k + PREFETCH_FRAMES < n else None for k in range(n)]
    root = str(store_root)
    tasks = [
        _FrameTask(root, k, pose, near[k], label_config, sparsify_config, camera, ahead[k])
        for k, pose in enumerate(pose_arr)
    ]
    runner = SerialExecutor() if executor is None else executor
    return tuple(runner.map(_prepare_frame, tasks, on_progress=on_progress))
