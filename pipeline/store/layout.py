"""Storage layout of a sequence's arrays: which keys exist and what each may hold.

Keys are relative POSIX paths below one :class:`~pipeline.store.arraystore.ArrayStore` root, in
the product ``<data_dir>/sequences/<sequence_id>/``; the store adds the ``.npy`` suffix.
Layout::

    <data_dir>/
      arborist.db               SQLite database (default)
      secret_key                generated on first run (0600)
      sequences/<sequence_id>/
        frames/NNNNNN.points.npy     per-frame camera-frame points, float32, H x W x 3
                                     organized or N x 3, NaN = no depth
        frames/NNNNNN.colors.npy     optional uint8 colours, same leading shape
        sparse/NNNNNN.points.npy     128-line sparsified frame, float32 N x 4 (x y z intensity)
    sparse/sparsify.json         SparsifyConfig the sparse frames were made with (not an array key;
                                 pipeline.export.sparsify_record)
        map/points.npy               fused global map, float32 N x 3 (world frame)
        map/colors.npy               optional uint8 N x 3
        clustersets/<id>/ground.npy  bool N, ground mask of the map used by that run
        labelsets/<id>/boxes.npy     float64 M x 10 per-frame boxes: frame, cluster id, x y z,
                                     dx dy dz, yaw (camera frame), frame points inside
        detections/<detector>.npy    float64 M x 9 per-frame detections: frame, x y z, dx dy dz,
                                     yaw (camera frame), score
        detectionruns/<id>/detections.npy  float64 M x 7, one detection run's rows of
                                     pipeline.detectors.base.DETECTION_COLUMNS (camera frame)
        trackruns/<id>/tracks.npy    float64 M x 10 every frame's live tracks: frame, then
                                     pipeline.tracking.FRAME_TRACK_COLUMNS (camera frame)
        trackruns/<id>/tree_map.npy  float64 K x 8 tree map, pipeline.tracking.TREE_MAP_COLUMNS:
                                     id, x, y (world frame), diameter, diameter sd, observations,
                                     first frame, last frame
        trackruns/<id>/files/        the tracker's files: tree_map.csv, .geojson, .ply, tracks/
        clustersets/<id>/labels.npy  int32 N, cluster label per map point (-1 = noise)
        trajectory/poses.npy         float64 N x 4 x 4, camera-to-world pose per frame
        trajectory/poses_refined.npy float64 N x 4 x 4, the poses refined by ICP (map.fuse with
                                     refine_poses; the map was fused with them)
        trajectory/timestamps.npy    float64 N, seconds
        ground_truth/                copies of a simulated sequence's trees.csv, poses_true.txt
        stages/<stage>/<artefact>.npy  an output of a declared stage (pipeline.stages) that the app
                                     runs without a service of its own
        *.npy.meta.json              sidecar: size, sha256, shape, dtype
      exports/                      KITTI-style datasets
      models/                       detector checkpoints

This module holds the key helpers, the key and prefix validation every store call applies,
and the frame dtype/shape checks of :meth:`ArrayStore.write_frame`. See ``docs/storage.md``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = [
    "FRAME_PARTS",
    "MAP_COLORS_KEY",
    "MAP_POINTS_KEY",
    "MAX_FRAME_INDEX",
    "POSES_KEY",
    "POSES_REFINED_KEY",
    "STORED_ARTEFACTS",
    "TIMESTAMPS_KEY",
    "check_frame",
    "clusterset_ground_key",
    "clusterset_labels_key",
    "detection_run_key",
    "detections_key",
    "frame_key",
    "label_set_key",
    "stage_output_key",
    "track_run_key",
    "validate_key",
    "validate_prefix",
]

#: Frame kinds and the parts each kind may hold (see the layout in the module docstring).
FRAME_PARTS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {"frames": ("points", "colors"), "sparse": ("points",)}
)
MAX_FRAME_INDEX = 999_999
MAP_POINTS_KEY = "map/points"
MAP_COLORS_KEY = "map/colors"
POSES_KEY = "trajectory/poses"
POSES_REFINED_KEY = "trajectory/poses_refined"
TIMESTAMPS_KEY = "trajectory/timestamps"
#: Artefacts of :mod:`pipeline.stages` held in one array under a fixed key (what a declared stage
#: without a service of its own may read).
STORED_ARTEFACTS: Mapping[str, str] = MappingProxyType({"map": MAP_POINTS_KEY, "poses": POSES_KEY})

_PART_RE = re.compile(r"[A-Za-z0-9._-]{1,200}")
_PREFIX_RE = re.compile(r"[A-Za-z0-9._/-]*")


def frame_key(kind: str, index: int | np.integer[Any], part: str) -> str:
    """Key of one per-frame array, e.g. ``frame_key("frames", 12, "points")``.

    Parameters
    ----------
    kind : {"frames", "sparse"}
        Frame kind (directory), see :data:`FRAME_PARTS`.
    index : int
        Frame index, ``0 <= index <= 999999``; zero-padded to six digits.
    part : str
        ``"points"`` or ``"colors"`` for ``"frames"``; ``"points"`` for ``"sparse"``.

    Returns
    -------
    key : str
        ``"<kind>/<NNNNNN>.<part>"``, e.g. ``"frames/000012.points"``.
    """
    if kind not in FRAME_PARTS:
        raise ValueError(f"unknown frame kind {kind!r}; expected one of {sorted(FRAME_PARTS)}")
    if part not in FRAME_PARTS[kind]:
        raise ValueError(f"unknown part {part!r} for kind {kind!r}; expected {FRAME_PARTS[kind]}")
    if isinstance(index, bool) or not isinstance(index, int | np.integer):
        raise ValueError(f"frame index must be an int, got {type(index).__name__}")
    if not 0 <= int(index) <= MAX_FRAME_INDEX:
        raise ValueError(f"frame index must be in [0, {MAX_FRAME_INDEX}], got {index}")
    return f"{kind}/{int(index):06d}.{part}"


def clusterset_labels_key(clusterset_id: int | np.integer[Any]) -> str:
    """Key of a cluster set's label array: ``"clustersets/<id>/labels"`` (``id >= 0``)."""
    return f"clustersets/{_clusterset_id(clusterset_id)}/labels"


def clusterset_ground_key(clusterset_id: int | np.integer[Any]) -> str:
    """Key of a cluster set's ground mask: ``"clustersets/<id>/ground"`` (``id >= 0``)."""
    return f"clustersets/{_clusterset_id(clusterset_id)}/ground"


def label_set_key(label_set_id: int | np.integer[Any]) -> str:
    """Key of a label set's per-frame boxes: ``"labelsets/<id>/boxes"`` (``id >= 0``)."""
    return f"labelsets/{_clusterset_id(label_set_id)}/boxes"


def detections_key(detector: str) -> str:
    """Key of a detector's per-frame detections: ``"detections/<detector>"``."""
    if (
        not isinstance(detector, str)
        or not _PART_RE.fullmatch(detector)
        or detector.startswith(".")
    ):
        raise ValueError(f"detector name must be a plain name, got {detector!r}")
    return f"detections/{detector}"


def detection_run_key(run_id: int | np.integer[Any]) -> str:
    """Key of a detection run's rows: ``"detectionruns/<id>/detections"`` (``id >= 0``)."""
    return f"detectionruns/{_clusterset_id(run_id)}/detections"


TRACK_RUN_PARTS = ("tracks", "tree_map")


def track_run_key(run_id: int | np.integer[Any], part: str) -> str:
    """Key of a tracking run's array: ``"trackruns/<id>/<part>"``, part ``tracks|tree_map``."""
    if part not in TRACK_RUN_PARTS:
        raise ValueError(f"unknown track run part {part!r}; expected one of {TRACK_RUN_PARTS}")
    return f"trackruns/{_clusterset_id(run_id)}/{part}"


def _clusterset_id(value: int | np.integer[Any]) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"clusterset id must be an int, got {type(value).__name__}")
    if value < 0:
        raise ValueError(f"clusterset id must be >= 0, got {value}")
    return int(value)


def stage_output_key(stage: str, artefact: str) -> str:
    """Key of an output of a declared stage run without a service: ``"stages/<stage>/<artefact>"``."""
    return validate_key(f"stages/{stage}/{artefact}")


def validate_key(key: object) -> str:
    """Return ``key`` if it is a safe relative key, else raise ``ValueError``.

    A key is a ``/``-separated path of 1 to 1024 characters whose parts are 1 to 200
    characters of ``[A-Za-z0-9._-]``, none starting with ``.`` (temporary files) or holding
    ``.npy`` (the store's suffixes); ``..``, ``\\`` and a leading ``/`` are rejected.
    """
    if not isinstance(key, str):
        raise ValueError(f"array key must be a str, got {type(key).__name__}")
    if not key or len(key) > 1024:
        raise ValueError(f"array key must have 1 to 1024 characters, got {len(key)}")
    if "\\" in key or key.startswith("/") or ".." in key:
        raise ValueError(f"array key {key!r} must be a relative POSIX path without '..' or '\\'")
    for part in key.split("/"):
        if not _PART_RE.fullmatch(part):
            raise ValueError(
                f"array key {key!r}: part {part!r} must be 1 to 200 characters of [A-Za-z0-9._-]"
            )
        if part.startswith(".") or ".npy" in part:
            raise ValueError(f"array key {key!r}: part {part!r} starts with '.' or has '.npy'")
    return key


def validate_prefix(prefix: object) -> str:
    """Return ``prefix`` if it is a relative string of ``[A-Za-z0-9._/-]`` without ``..``."""
    if not isinstance(prefix, str) or not _PREFIX_RE.fullmatch(prefix):
        raise ValueError(f"prefix {prefix!r} must be a str of [A-Za-z0-9._/-]")
    if prefix.startswith("/") or ".." in prefix:
        raise ValueError(f"prefix {prefix!r} must be relative and must not contain '..'")
    return prefix


def check_frame(
    kind: str, index: int, points: np.ndarray, colors: np.ndarray | None
) -> tuple[str, str | None]:
    """Check one frame's arrays against the layout; return ``(points_key, colors_key)``.

    ``colors_key`` is None for ``kind="sparse"`` (which has no colours). Raises
    ``ValueError`` for a bad kind or index (see :func:`frame_key`), points that are not
    float32 of shape (H, W, 3) or (N, 3) (``"frames"``) or (N, 4) (``"sparse"``), colours
    that are not uint8 of the points' shape, or colours given for ``"sparse"``.
    """
    points_key = frame_key(kind, index, "points")
    if not isinstance(points, np.ndarray) or points.dtype != np.float32:
        raise ValueError(f"{points_key}: points must be a float32 ndarray")
    want = (4,) if kind == "sparse" else (3,)
    ok_ndim = points.ndim == 2 or (kind == "frames" and points.ndim == 3)
    if not ok_ndim or points.shape[-1:] != want:
        layout = "(N, 4)" if kind == "sparse" else "(H, W, 3) or (N, 3)"
        raise ValueError(f"{points_key}: points must have shape {layout}, got {points.shape}")
    if kind != "frames":
        if colors is not None:
            raise ValueError(f"{points_key}: kind 'sparse' has no colors")
        return points_key, None
    colors_key = frame_key(kind, index, "colors")
    if colors is not None:
        if not isinstance(colors, np.ndarray) or colors.dtype != np.uint8:
            raise ValueError(f"{colors_key}: colors must be a uint8 ndarray")
        if colors.shape != points.shape:
            raise ValueError(f"{colors_key}: colors shape {colors.shape} != points {points.shape}")
    return points_key, colors_key
