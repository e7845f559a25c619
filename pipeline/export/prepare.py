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

Overlapping I/O with work. An executor task is a chunk of :data:`CHUNK_FRAMES` consecutive
frames. Before each frame the kernel is asked (``posix_fadvise(WILLNEED)``, where the platform
has it) to start reading the files of the frame :data:`PREFETCH_FRAMES` ahead, so that the disk
reads while the worker computes (a long sequence does not fit in the page cache: its frames come
from disk), and each sparse scan is written, with its fsyncs, by a thread of the task while the
next frame is computed. Progress is reported per chunk, in frames.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, ProgressCallback, SerialExecutor
from pipeline.geometry.transforms import check_transform
from pipeline.labels import (
    FrameLabel,
    LabelConfig,
    check_feet,
    clusters_in_reach,
    frame_labels,
)
from pipeline.sparsify import SparsifyConfig, sparsify
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import frame_key

__all__ = [
    "CHUNK_FRAMES",
    "PREFETCH_FRAMES",
    "FramePrepared",
    "PinholeCamera",
    "label_and_sparsify",
]

FloatArray = npt.NDArray[np.float64]

#: How many frames ahead a frame's task asks the kernel to read (about 14 MB a 720p frame).
PREFETCH_FRAMES = 4
#: Consecutive frames per executor task (progress is reported per chunk, in frames).
CHUNK_FRAMES = 8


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
class _Frame:
    index: int
    pose: FloatArray
    hulls: Mapping[int, FloatArray]  # only the clusters that can be in range of this frame
    prefetch: int | None  # a later frame whose files to read ahead


@dataclass(frozen=True)
class _ChunkTask:
    store_root: str
    frames: tuple[_Frame, ...]
    label_config: LabelConfig
    sparsify_config: SparsifyConfig
    camera: PinholeCamera
    feet: Mapping[int, FloatArray]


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


def _compute_frame(
    store: ArrayStore, frame: _Frame, task: _ChunkTask
) -> tuple[tuple[FrameLabel, ...], npt.NDArray[np.float32]]:
    """Read and verify one frame once; its labels and its sparse scan."""
    if frame.prefetch is not None:
        _read_ahead(store, frame.prefetch)
    points = np.asarray(store.read(frame_key("frames", frame.index, "points")))
    colors_key = frame_key("frames", frame.index, "colors")
    colors = np.asarray(store.read(colors_key)) if store.exists(colors_key) else None
    cam = task.camera
    labels: tuple[FrameLabel, ...] = ()
    if frame.hulls:
        feet = {c: task.feet[c] for c in frame.hulls if c in task.feet}
        labels = frame_labels(
            frame.hulls, frame.pose, points, task.label_config, feet=feet,
            fx_px=cam.fx_px, fy_px=cam.fy_px, cx_px=cam.cx_px, cy_px=cam.cy_px,
        )  # fmt: skip
    sparse = sparsify(
        points, config=task.sparsify_config, colors=colors,
        fx_px=cam.fx_px, image_width_px=cam.image_width_px,
        cx_px=cam.cx_px, cy_px=cam.cy_px, fy_px=cam.fy_px,
    )  # fmt: skip
    return labels, sparse


def _prepare_chunk(task: _ChunkTask) -> tuple[FramePrepared, ...]:
    """The frames of one chunk in order; each sparse scan is written (and fsynced) by a thread
    while the next frame is computed. Waits for every write; the first error propagates."""
    store = ArrayStore(task.store_root)
    out: list[FramePrepared] = []
    with ThreadPoolExecutor(1) as writer:
        pending: Future[object] | None = None
        for frame in task.frames:
            labels, sparse = _compute_frame(store, frame, task)
            if pending is not None:
                pending.result()
            pending = writer.submit(store.write_frame, frame.index, sparse, kind="sparse")
            out.append(FramePrepared(labels, len(sparse)))
        if pending is not None:
            pending.result()
    return tuple(out)


def _check_camera(camera: PinholeCamera, labels: LabelConfig, scan: SparsifyConfig) -> None:
    """Raise the ValueError a frame would raise for bad intrinsics, before any frame is read."""
    empty = np.zeros((0, 3), dtype=np.float32)
    c = camera
    frame_labels({}, np.eye(4), empty, labels, fx_px=c.fx_px, fy_px=c.fy_px, cx_px=c.cx_px,
                 cy_px=c.cy_px)  # fmt: skip
    sparsify(empty, config=scan, fx_px=c.fx_px, image_width_px=c.image_width_px, cx_px=c.cx_px,
             cy_px=c.cy_px, fy_px=c.fy_px)  # fmt: skip


def label_and_sparsify(
    store_root: str,
    hulls: Mapping[int, npt.ArrayLike],
    poses: npt.ArrayLike,
    *,
    label_config: LabelConfig | None = None,
    sparsify_config: SparsifyConfig | None = None,
    camera: PinholeCamera | None = None,
    feet: Mapping[int, npt.ArrayLike] | None = None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> tuple[FramePrepared, ...]:
    """Label every stored frame and write its sparse scan, reading each frame once.

    Parameters
    ----------
    store_root : str
        Root of the sequence's :class:`~pipeline.store.arraystore.ArrayStore`; frame ``k`` is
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
    feet : mapping of int to array-like of shape (3,), optional
        World-frame feet of the clusters' trees (:func:`pipeline.labels.frame_labels`).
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
        (:class:`~pipeline.store.records.ArrayIntegrityError`); ``FileNotFoundError`` for a missing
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
    foot_of = check_feet(feet)
    near = clusters_in_reach(clean, pose_arr, label_config.max_range_m)
    n = len(pose_arr)
    frames = [
        _Frame(k, pose, near[k], k + PREFETCH_FRAMES if k + PREFETCH_FRAMES < n else None)
        for k, pose in enumerate(pose_arr)
    ]
    root = str(store_root)
    chunks = [
        _ChunkTask(
            root,
            tuple(frames[i : i + CHUNK_FRAMES]),
            label_config,
            sparsify_config,
            camera,
            foot_of,
        )
        for i in range(0, n, CHUNK_FRAMES)
    ]
    runner = SerialExecutor() if executor is None else executor
    progress = None
    if on_progress is not None:
        report = on_progress

        def progress(done: int, total: int) -> None:  # chunks done -> frames done
            report(n if done == total else done * CHUNK_FRAMES, n)

    done = runner.map(_prepare_chunk, chunks, on_progress=progress)
    return tuple(frame for chunk in done for frame in chunk)
