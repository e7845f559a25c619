"""Depth images (RGB-D cameras, TUM convention) to organized point clouds in our camera frame.

Depth folder layout
-------------------
::

    <root>/
        depth/*.png          required: 16-bit single-channel PNGs, sorted by file name
        rgb/*.png | left/*   optional colour images, same count, names and size order as depth/
        calibration.yaml     required (see :mod:`pipeline.io.sequence.folder`; ``baseline`` is
                             required by the format but unused for depth cameras)
        poses.txt            required: one pose per depth image, TUM/paper line format
                             (``t tx ty tz qx qy qz qw``) or KITTI 12-value lines with times.txt
        times.txt            only with KITTI-format poses (else frames are ``i / rate_hz``)

A depth pixel value ``v`` is ``v / depth_scale`` metres along the optical axis (TUM: 5000 per metre);
``0`` means no depth. TUM's ``depth.txt`` / ``rgb.txt`` association lists are not read: image ``i`` in
name order goes with pose line ``i``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.ingest.headers import check_image_frames
from pipeline.ingest.limits import IngestLimits
from pipeline.ingest.source import Calibration, Frame, optical_points_to_camera
from pipeline.io.formats.poses import read_folder_poses
from pipeline.io.sequence.folder import CALIBRATION_FILE, POSES_FILE, read_calibration

__all__ = [
    "IMAGE_SUFFIXES",
    "DepthFolderSource",
    "compute_depth_frame",
    "depth_to_points",
    "list_image_files",
    "open_depth_folder",
    "read_color_image",
    "read_depth_png",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")
TUM_DEPTH_SCALE = 5000.0


def _check_depth_scale(depth_scale: float, where: Path | str) -> float:
    if isinstance(depth_scale, bool) or not (
        isinstance(depth_scale, int | float) and math.isfinite(depth_scale) and depth_scale > 0
    ):
        raise ValueError(f"{where}: depth_scale must be a positive number, got {depth_scale!r}")
    return float(depth_scale)


def list_image_files(folder: Path) -> tuple[Path, ...]:
    """Image files (by suffix, see ``IMAGE_SUFFIXES``) in ``folder``, sorted by name.

    Raises ValueError naming the folder when it is missing or holds no images.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: missing image folder")
    files = sorted(
        p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
    )
    if not files:
        raise ValueError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    return tuple(files)


def read_depth_png(path: Path, *, depth_scale: float = TUM_DEPTH_SCALE) -> npt.NDArray[np.float32]:
    """Read a 16-bit depth image as metres.

    Parameters
    ----------
    path : Path
        Single-channel 16-bit PNG (or other 16-bit format OpenCV reads).
    depth_scale : float, default=5000.0
        Pixel value per metre (TUM RGB-D: 5000), > 0.

    Returns
    -------
    ndarray of shape (H, W), float32
        Depth along the optical axis in metres; NaN where the value is 0 (no depth).

    Raises
    ------
    ValueError
        Naming the file: missing or unreadable file, not single-channel 16-bit, bad scale.
    """
    path = Path(path)
    scale = _check_depth_scale(depth_scale, path)
    if not path.is_file():
        raise ValueError(f"{path}: missing depth image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: unreadable depth image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        channels = 1 if raw.ndim == 2 else raw.shape[2]
        raise ValueError(
            f"{path}: depth image must be single-channel 16-bit, got {channels} channel(s) of "
            f"{raw.dtype} ({8 * raw.dtype.itemsize}-bit)"
        )
    depth = raw.astype(np.float32) / np.float32(scale)
    depth[raw == 0] = np.nan
    return depth


def read_color_image(
    path: Path, *, image_hw: tuple[int, int] | None = None
) -> npt.NDArray[np.uint8]:
    """Read an 8-bit image as RGB ``(H, W, 3)`` uint8 (grey images are replicated to 3 channels).

    Raises ValueError naming the file when it is missing, unreadable, not 8-bit or not of size
    ``image_hw`` (height, width) when given.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing image")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ValueError(f"{path}: unreadable image")
    if raw.dtype != np.uint8:
        raise ValueError(f"{path}: colour image must be 8-bit, got {raw.dtype}")
    if raw.ndim == 2:
        rgb = cv2.cvtColor(raw, cv2.COLOR_GRAY2RGB)
    elif raw.shape[2] == 3:
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
    elif raw.shape[2] == 4:
        rgb = cv2.cvtColor(raw, cv2.COLOR_BGRA2RGB)
    else:
        raise ValueError(f"{path}: unsupported channel count {raw.shape[2]}")
    if image_hw is not None and rgb.shape[:2] != image_hw:
        raise ValueError(
            f"{path}: image is {rgb.shape[0]} x {rgb.shape[1]} (height x width) but expected "
            f"{image_hw[0]} x {image_hw[1]}"
        )
    return np.ascontiguousarray(rgb, dtype=np.uint8)


def depth_to_points(
    depth_m: npt.ArrayLike,
    calibration: Calibration,
    *,
    max_depth_m: float | None = None,
) -> npt.NDArray[np.float32]:
    """Back-project an optical-axis depth image to an organized cloud in our camera frame.

    ``z_opt = depth``, ``x_opt = (u - cx) z / fx``, ``y_opt = (v - cy) z / fy`` at pixel column
    ``u`` and row ``v``, then converted to x forward, y left, z up.

    Parameters
    ----------
    depth_m : array-like of shape (H, W)
        Depth in metres; NaN, inf or <= 0 is no depth.
    calibration : Calibration
        Intrinsics; its image size must be (W, H).
    max_depth_m : float, optional
        Depths beyond this (metres) become NaN; None keeps all.

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Points in metres, NaN where there is no depth.
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    hw = (calibration.image_height_px, calibration.image_width_px)
    if depth.shape != hw:
        raise ValueError(f"depth image has shape {depth.shape} but calibration says {hw} (H, W)")
    valid = np.isfinite(depth) & (depth > 0)
    if max_depth_m is not None:
        valid &= depth <= np.float32(max_depth_m)
    z = np.where(valid, depth, np.float32(np.nan))
    u = (np.arange(hw[1], dtype=np.float32) - np.float32(calibration.cx_px)) / np.float32(
        calibration.fx_px
    )
    v = (np.arange(hw[0], dtype=np.float32) - np.float32(calibration.cy_px)) / np.float32(
        calibration.fy_px
    )
    optical = np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)
    return optical_points_to_camera(optical)


@dataclass(frozen=True)
class DepthFrameTask:
    """Everything needed to compute one depth frame in a worker process (picklable).

    Parameters
    ----------
    depth_path : Path
        16-bit depth image.
    color_path : Path or None
        Colour image of the same size, or None.
    calibration : Calibration
    depth_scale : float
        Pixel value per metre.
    max_depth_m : float or None
        Depth cutoff in metres.
    """

    depth_path: Path
    color_path: Path | None
    calibration: Calibration
    depth_scale: float = TUM_DEPTH_SCALE
    max_depth_m: float | None = None


def compute_depth_frame(task: DepthFrameTask) -> Frame:
    """Load one depth (and colour) image into a :class:`Frame` (module level, picklable)."""
    cal = task.calibration
    hw = (cal.image_height_px, cal.image_width_px)
    depth = read_depth_png(task.depth_path, depth_scale=task.depth_scale)
    if depth.shape != hw:
        raise ValueError(
            f"{task.depth_path}: depth image is {depth.shape[0]} x {depth.shape[1]} but the "
            f"calibration says {hw[0]} x {hw[1]} (height x width)"
        )
    colors = None if task.color_path is None else read_color_image(task.color_path, image_hw=hw)
    points = depth_to_points(depth, cal, max_depth_m=task.max_depth_m)
    return Frame(points=points, colors=colors)


@dataclass(frozen=True, eq=False)
class DepthFolderSource:
    """A depth folder (see the module docstring) opened for ingest; frames load lazily.

    Build with :func:`open_depth_folder`. Implements
    :class:`~pipeline.ingest.source.SequenceSource`.
    """

    root: Path
    calibration: Calibration
    timestamps_s: npt.NDArray[np.float64]
    poses: npt.NDArray[np.float64]
    depth_paths: tuple[Path, ...]
    color_paths: tuple[Path, ...] | None
    depth_scale: float = TUM_DEPTH_SCALE
    max_depth_m: float | None = None
    format: str = "depth"

    def __len__(self) -> int:
        return len(self.depth_paths)

    def check_limits(self, limits: IngestLimits) -> None:
        """One point per depth pixel: limits from the image headers (no image decoded)."""
        check_image_frames(
            self.root, self.depth_paths, limits, with_colors=self.color_paths is not None
        )

    def frame_task(self, index: int) -> DepthFrameTask:
        """The picklable work item of frame ``index`` (for ``Executor.map(compute_depth_frame, ...)``)."""
        if not 0 <= index < len(self.depth_paths):
            raise IndexError(f"frame index {index} out of range 0..{len(self.depth_paths) - 1}")
        color = None if self.color_paths is None else self.color_paths[index]
        return DepthFrameTask(
            self.depth_paths[index], color, self.calibration, self.depth_scale, self.max_depth_m
        )

    def load_frame(self, index: int) -> Frame:
        """Frame ``index``: organized float32 points in the camera frame, NaN where no depth."""
        return compute_depth_frame(self.frame_task(index))


def open_depth_folder(
    root: Path,
    *,
    depth_scale: float = TUM_DEPTH_SCALE,
    max_depth_m: float | None = None,
    poses_file: str = POSES_FILE,
    pose_convention: Literal["camera", "optical"] = "camera",
    rate_hz: float = 30.0,
) -> DepthFolderSource:
    """Open and validate a depth folder (images are listed, not read).

    Parameters
    ----------
    root : Path
        The folder.
    depth_scale : float, default=5000.0
        Depth pixel value per metre.
    max_depth_m : float, optional
        Depth cutoff in metres.
    poses_file : str, default="poses.txt"
        Name of the poses file in ``root`` (e.g. ``"groundtruth.txt"``).
    pose_convention : {"camera", "optical"}, default="camera"
        Camera axes of a TUM-format poses file: ``"camera"`` for our / the paper's ``poses.txt``,
        ``"optical"`` for TUM RGB-D ground truth.
    rate_hz : float, default=30.0
        Frame rate for KITTI-format poses without ``times.txt``.

    Raises
    ------
    ValueError
        Naming the file: missing folder, images, calibration or poses; bad scale; image/pose
        count mismatch; colour/depth count mismatch; malformed calibration or poses.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a depth folder (no such directory)")
    scale = _check_depth_scale(depth_scale, root)
    if max_depth_m is not None and not (math.isfinite(max_depth_m) and max_depth_m > 0):
        raise ValueError(f"{root}: max_depth_m must be a positive number, got {max_depth_m!r}")
    calibration = read_calibration(root / CALIBRATION_FILE)
    depth_paths = list_image_files(root / "depth")
    color_paths = None
    for name in ("rgb", "left"):
        if (root / name).is_dir():
            color_paths = list_image_files(root / name)
            if len(color_paths) != len(depth_paths):
                raise ValueError(
                    f"{root / name}: {len(color_paths)} colour images but {root / 'depth'} has "
                    f"{len(depth_paths)} depth images"
                )
            break
    timestamps, poses = read_folder_poses(
        root, poses_file, tum_convention=pose_convention, rate_hz=rate_hz
    )
    if len(timestamps) != len(depth_paths):
        raise ValueError(
            f"{root / poses_file}: {len(timestamps)} poses but {root / 'depth'} has "
            f"{len(depth_paths)} depth images"
        )
    return DepthFolderSource(
        root, calibration, timestamps, poses, depth_paths, color_paths, scale, max_depth_m
    )
