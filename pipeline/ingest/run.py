"""Stream a :class:`~pipeline.ingest.source.SequenceSource` into an array store, frame by frame."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from pipeline.executor import Executor, SerialExecutor
from pipeline.ingest.limits import IngestLimits
from pipeline.ingest.source import SequenceSource
from pipeline.io.formats.map_cloud import (
    PROVIDED_COLORS_KEY,
    PROVIDED_POINTS_KEY,
    SHIFT_ABOVE_M,
    MapCloud,
    MapCloudSource,
    find_map_cloud,
    read_map_cloud,
)
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import (
    MAP_COLORS_KEY,
    MAP_POINTS_KEY,
    MAX_FRAME_INDEX,
    POSES_KEY,
    TIMESTAMPS_KEY,
)

ProgressCallback = Callable[[int, int], None]

GROUND_TRUTH_FILES = ("ground_truth/trees.csv", "ground_truth/poses_true.txt")


@dataclass(frozen=True)
class FrameStats:
    """What one stored frame holds."""

    index: int
    shape: tuple[int, ...]
    point_count: int
    has_colors: bool


@dataclass(frozen=True)
class IngestSummary:
    """Result of :func:`ingest_source`.

    Attributes
    ----------
    frames : tuple of FrameStats
        One per frame, in order.
    total_points : int
        Finite points over all frames.
    ground_truth_files : tuple of str
        Ground-truth files copied into the store (relative paths).
    map_points : int
        Points of the map stored with the recording: a map-only recording's map (``map/points``),
        or the provided ``map.ply`` of a recording with frames (``provided/points``); 0: none.
    map_origin_m : tuple of 3 float
        A map-only recording's origin (see :mod:`pipeline.io.formats.map_cloud`).
    map_file : str
        Name of the map file that was copied, "" when none.
    warnings : tuple of str
        Optional files that were left out, each with the reason (the recording is kept).
    """

    frames: tuple[FrameStats, ...]
    total_points: int
    ground_truth_files: tuple[str, ...]
    map_points: int = 0
    map_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    map_file: str = ""
    warnings: tuple[str, ...] = ()

    @property
    def frame_count(self) -> int:
        return len(self.frames)


def check_source(source: SequenceSource, limits: IngestLimits | None = None) -> None:
    """Validate what a source knows before any frame is read (``ValueError`` naming the source)."""
    bounds = limits or IngestLimits()
    n = len(source)
    if n == 0:
        raise ValueError(f"{source.root}: the sequence has no frames")
    if n > MAX_FRAME_INDEX + 1:
        raise ValueError(f"{source.root}: {n} frames; at most {MAX_FRAME_INDEX + 1} are supported")
    times = np.asarray(source.timestamps_s, dtype=np.float64)
    poses = np.asarray(source.poses, dtype=np.float64)
    if times.shape != (n,):
        raise ValueError(f"{source.root}: {times.shape[0]} timestamps for {n} frames")
    if poses.shape != (n, 4, 4):
        raise ValueError(f"{source.root}: poses have shape {poses.shape}, expected ({n}, 4, 4)")
    if not np.all(np.isfinite(times)) or not np.all(np.isfinite(poses)):
        raise ValueError(f"{source.root}: timestamps or poses contain NaN or inf")
    far = float(np.max(np.abs(poses[:, :3, 3])))
    if far > bounds.max_abs_coordinate_m:
        raise ValueError(
            f"{source.root}: a camera position is {far:.3g} m from the origin; at most "
            f"{bounds.max_abs_coordinate_m:.3g} m is accepted"
        )
    if n > 1 and np.any(np.diff(times) <= 0):
        bad = int(np.argmax(np.diff(times) <= 0)) + 1
        raise ValueError(f"{source.root}: timestamps not strictly increasing at frame {bad}")


def _store_frame(
    source: SequenceSource, store_root: str, limits: IngestLimits, index: int
) -> FrameStats:
    """Load frame ``index`` of ``source`` and write it; module level so that it pickles."""
    frame = source.load_frame(index)
    where = f"{source.root}, frame {index}"
    limits.check_point_count(where, int(np.prod(frame.points.shape[:-1])))
    limits.check_coordinates(where, frame.points)
    if not Path(store_root).is_dir():  # the ingest was abandoned: never recreate its folder
        raise ValueError(f"{store_root}: ingest target vanished")
    store = ArrayStore(store_root)
    store.write_frame(index, frame.points, frame.colors)
    finite = int(np.count_nonzero(np.all(np.isfinite(frame.points), axis=-1)))
    return FrameStats(index, tuple(frame.points.shape), finite, frame.colors is not None)


def ingest_source(
    source: SequenceSource,
    store_root: Path,
    *,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    limits: IngestLimits | None = None,
) -> IngestSummary:
    """Write every frame of ``source``, its poses and timestamps into a new store at ``store_root``.

    Parameters
    ----------
    source : SequenceSource
        The opened recording.
    store_root : Path
        Must not exist yet (the caller renames it into place after success).
    executor : Executor, default=SerialExecutor()
        Frames are loaded and written in parallel through it; memory stays bounded by its
        in-flight limit.
    on_progress : callable (done, total), optional
        Called after each frame; raising from it stops the ingest.
    limits : IngestLimits, default=IngestLimits()
        Points per frame, bytes per recording and coordinate bounds. Sources that can (the
        sequence folder) check them from file headers before any frame is read; every frame is
        checked again once loaded, before it is written.

    Raises
    ------
    ValueError
        For a malformed source or frame, naming the file. ``store_root`` may then hold a partial
        store that the caller removes.
    """
    bounds = limits or IngestLimits()
    check_source(source, bounds)
    check_limits = getattr(source, "check_limits", None)
    if callable(check_limits):
        check_limits(bounds)
    root = Path(store_root)
    if root.exists():
        raise ValueError(f"{root}: ingest target already exists")
    root.mkdir(parents=True)
    store = ArrayStore(root)
    store.write(POSES_KEY, np.ascontiguousarray(source.poses, dtype=np.float64))
    store.write(TIMESTAMPS_KEY, np.ascontiguousarray(source.timestamps_s, dtype=np.float64))
    run = executor or SerialExecutor()
    stats = run.map(
        partial(_store_frame, source, str(root), bounds),
        list(range(len(source))),
        on_progress=on_progress,
    )
    stored_bytes = sum(
        int(np.prod(s.shape)) * (4 + (1 if s.has_colors else 0)) for s in stats
    )  # float32 points, uint8 colours
    bounds.check_recording_bytes(source.root, stored_bytes)
    provided = find_map_cloud(Path(source.root)) if Path(source.root).is_dir() else None
    provided_points = 0
    warnings: list[str] = []
    if provided is not None:  # copied now: the recording's folder is never read again
        try:
            cloud = read_map_cloud(provided, bounds)
            if cloud.origin_m != (0.0, 0.0, 0.0):
                raise ValueError(
                    f"{provided}: coordinates beyond {SHIFT_ABOVE_M:.0f} m; a provided map must "
                    "be in the world frame of the recording's poses"
                )
        except ValueError as exc:  # optional: the frames are ingested, the map is left out
            warnings.append(f"provided map left out: {exc}")
        else:
            _write_map(store, PROVIDED_POINTS_KEY, PROVIDED_COLORS_KEY, cloud)
            provided_points = len(cloud.points)
    copied = []
    for rel in GROUND_TRUTH_FILES:
        src = Path(source.root) / rel
        if src.is_file():
            dst = root / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            copied.append(rel)
    return IngestSummary(
        frames=tuple(stats),
        total_points=sum(s.point_count for s in stats),
        ground_truth_files=tuple(copied),
        map_points=provided_points,
        map_file=provided.name if provided is not None and provided_points else "",
        warnings=tuple(warnings),
    )


def _write_map(store: ArrayStore, points_key: str, colors_key: str, cloud: MapCloud) -> None:
    store.write(points_key, cloud.points)
    if cloud.colors is not None:
        store.write(colors_key, cloud.colors)


def ingest_map(
    source: MapCloudSource, store_root: Path, *, limits: IngestLimits | None = None
) -> IngestSummary:
    """Store a map-only recording: its cloud becomes the store's ``map/points`` (and colours).

    Parameters
    ----------
    source : MapCloudSource
        The opened cloud file.
    store_root : Path
        Must not exist yet (the caller renames it into place after success).
    limits : IngestLimits, default=the source's
        Bytes of the stored map and coordinate bounds.

    Returns
    -------
    IngestSummary
        No frames; ``total_points`` and ``map_points`` are the map's points, ``map_origin_m`` its
        origin, ``map_file`` the file's name. Empty trajectory arrays (0 poses) are stored.

    Raises
    ------
    ValueError
        Naming the file, for an unreadable, empty or too large cloud.
    """
    bounds = limits or source.limits
    cloud = read_map_cloud(source.path, bounds)
    root = Path(store_root)
    if root.exists():
        raise ValueError(f"{root}: ingest target already exists")
    root.mkdir(parents=True)
    store = ArrayStore(root)
    store.write(POSES_KEY, np.zeros((0, 4, 4), dtype=np.float64))
    store.write(TIMESTAMPS_KEY, np.zeros(0, dtype=np.float64))
    _write_map(store, MAP_POINTS_KEY, MAP_COLORS_KEY, cloud)
    return IngestSummary(
        frames=(),
        total_points=len(cloud.points),
        ground_truth_files=(),
        map_points=len(cloud.points),
        map_origin_m=cloud.origin_m,
        map_file=source.path.name,
    )
