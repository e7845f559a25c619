"""A map-only recording: one point cloud file (TLS, ALS or a SLAM map) that is the map itself.

A ``.las``, ``.laz``, ``.ply`` or ``.pcd`` file, or a folder holding only a ``map.ply`` (or the
paper code's ``map.obj``), is a recording without camera frames. It is ingested as the sequence's
map (copied into the store; the file is never read again), then ground-removed, clustered, reviewed
and exported as a tree map like a fused map. Coordinates are the file's own (metres, z up).

Georeferenced clouds (UTM coordinates of 10^5 - 10^7 m) do not fit float32 at centimetre
precision, so the map is stored relative to an origin: when a coordinate's magnitude exceeds
:data:`SHIFT_ABOVE_M`, ``origin_m`` is the floor of the cloud's minimum corner, else it is zero.
The tree map adds it back, so its coordinates are the file's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pipeline.ingest.limits import IngestLimits
from pipeline.io.formats.pointfiles import (
    POINT_FILE_EXTENSIONS,
    cloud_header_point_count,
    read_cloud_file,
)
from pipeline.io.sequence.folder import Frame

__all__ = [
    "MAP_CLOUD_FILES",
    "PROVIDED_COLORS_KEY",
    "PROVIDED_POINTS_KEY",
    "SHIFT_ABOVE_M",
    "MapCloud",
    "MapCloudSource",
    "find_map_cloud",
    "read_map_cloud",
]

MAP_CLOUD_FILES = ("map.ply", "map.obj")
"""Names of a provided map inside a recording folder."""
PROVIDED_POINTS_KEY = "provided/points"
"""Store key of the provided map of a recording with frames, copied at ingest (float32 N x 3)."""
PROVIDED_COLORS_KEY = "provided/colors"
SHIFT_ABOVE_M = 10_000.0
"""A cloud with a coordinate beyond this magnitude (metres) is stored relative to an origin."""
_BYTES_PER_POINT = 3 * 4 + 3  # float32 xyz, uint8 rgb


@dataclass(frozen=True, eq=False)
class MapCloud:
    """A map read from a point file.

    Attributes
    ----------
    points : ndarray of shape (N, 3), float32
        Finite points relative to ``origin_m``, metres.
    colors : ndarray of shape (N, 3), uint8, or None
        RGB per point.
    origin_m : tuple of 3 float
        Added to ``points`` gives the file's coordinates, metres.
    dropped_points : int
        Non-finite points of the file that were left out.
    """

    points: npt.NDArray[np.float32]
    colors: npt.NDArray[np.uint8] | None
    origin_m: tuple[float, float, float]
    dropped_points: int

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] != 3 or self.points.dtype != np.float32:
            raise ValueError(f"points must be float32 of shape (N, 3), got {self.points.shape}")
        if self.colors is not None and self.colors.shape != self.points.shape:
            raise ValueError("colors must have the shape of points")


def find_map_cloud(folder: Path) -> Path | None:
    """The provided map file of a recording folder (``map.ply``, then ``map.obj``), or None."""
    for name in MAP_CLOUD_FILES:
        candidate = Path(folder) / name
        if candidate.is_file():
            return candidate
    return None


def read_map_cloud(path: Path, limits: IngestLimits | None = None) -> MapCloud:
    """Read a map cloud file, within ``limits``.

    Parameters
    ----------
    path : Path
        A ``.las``, ``.laz``, ``.ply`` or ``.pcd`` file, or ``map.obj`` (PLY content).
    limits : IngestLimits, default=IngestLimits()
        ``max_recording_bytes`` bounds the stored map (checked from the header before reading,
        when the header says); ``max_abs_coordinate_m`` bounds the coordinates after the shift
        to the origin.

    Raises
    ------
    ValueError
        Naming the file: unreadable, fewer than 3 finite points, too large, or coordinates out
        of bounds.
    """
    from pipeline.io.formats.pointfiles import read_map_ply

    bounds = limits or IngestLimits()
    p = Path(path)
    claimed = cloud_header_point_count(p) if p.suffix.lower() in POINT_FILE_EXTENSIONS else None
    if claimed is not None:
        bounds.check_recording_bytes(p, claimed * _BYTES_PER_POINT)
    if p.suffix.lower() == ".obj":
        points32, colors = read_map_ply(p)
        raw = points32.astype(np.float64)
    else:
        raw, colors = read_cloud_file(p)
    bounds.check_recording_bytes(p, len(raw) * _BYTES_PER_POINT)
    finite = np.all(np.isfinite(raw), axis=1)
    dropped = int(len(raw) - np.count_nonzero(finite))
    if dropped:
        raw = raw[finite]
        colors = colors[finite] if colors is not None else None
    if len(raw) < 3:
        raise ValueError(f"{p}: {len(raw)} finite points; a map needs at least 3")
    origin = (0.0, 0.0, 0.0)
    if float(np.max(np.abs(raw))) > SHIFT_ABOVE_M:
        low = raw.min(axis=0)
        origin = (float(math.floor(low[0])), float(math.floor(low[1])), float(math.floor(low[2])))
    shifted = raw - np.asarray(origin)
    bounds.check_coordinates(p, shifted)
    return MapCloud(
        points=np.ascontiguousarray(shifted, dtype=np.float32),
        colors=None if colors is None else np.ascontiguousarray(colors, dtype=np.uint8),
        origin_m=origin,
        dropped_points=dropped,
    )


@dataclass(frozen=True, eq=False)
class MapCloudSource:
    """A map-only recording opened for ingest: a :class:`SequenceSource` with no frames.

    ``load_map`` reads the cloud; ``timestamps_s`` and ``poses`` are empty (shapes (0,) and
    (0, 4, 4)), ``calibration`` None. ``path`` is the cloud file, ``root`` the file as given.
    """

    path: Path
    format: str = "map"
    limits: IngestLimits = field(default_factory=IngestLimits)

    @property
    def root(self) -> Path:
        return self.path

    @property
    def calibration(self) -> None:
        return None

    @property
    def timestamps_s(self) -> npt.NDArray[np.float64]:
        return np.zeros(0, dtype=np.float64)

    @property
    def poses(self) -> npt.NDArray[np.float64]:
        return np.zeros((0, 4, 4), dtype=np.float64)

    def __len__(self) -> int:
        return 0

    def preflight(self) -> None:
        """Check the header (point count against the size limit) without reading the points."""
        if self.path.suffix.lower() in POINT_FILE_EXTENSIONS:
            claimed = cloud_header_point_count(self.path)
            if claimed is not None:
                self.limits.check_recording_bytes(self.path, claimed * _BYTES_PER_POINT)

    def load_frame(self, index: int) -> Frame:
        raise IndexError(f"{self.path}: a map-only recording has no camera frames")

    def load_map(self) -> MapCloud:
        return read_map_cloud(self.path, self.limits)
