"""Rectified stereo pairs to organized pseudo-lidar clouds (OpenCV semi-global block matching).

Stereo folder layout
--------------------
::

    <root>/
        image_2/ + image_3/     left / right colour images (KITTI odometry naming), or
        left/ + right/          left / right images; same file names in both, sorted by name
        calib.txt               KITTI calibration (P0..P3; the colour cameras P2, P3 are used), or
        calibration.yaml        our calibration (see :mod:`pipeline.io.sequence.folder`)
        poses.txt               one pose per pair: TUM/paper line format (``t tx ty tz qx qy qz
                                qw``) or KITTI 12-value lines
        times.txt               with KITTI-format poses (else frames are ``i / rate_hz``)

Images must be rectified (epipolar lines are image rows). Depth along the optical axis is
``fx * baseline / disparity``; points are returned in our camera frame (x forward, y left, z up) of
the *left* camera. KITTI-format poses are of camera 0, so with ``calib.txt`` :func:`open_stereo_folder`
moves them to camera 2 with the offset in ``P2`` (about 6 cm); TUM/paper-format poses are taken to be
of the left camera already.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.ingest.headers import check_image_frames
from pipeline.ingest.limits import IngestLimits
from pipeline.ingest.source import OPT_TO_CAM, Calibration, Frame
from pipeline.io.formats.depth import depth_to_points, list_image_files, read_color_image
from pipeline.io.formats.poses import detect_pose_format, read_folder_poses
from pipeline.io.sequence.folder import CALIBRATION_FILE, POSES_FILE, read_calibration

__all__ = [
    "KITTI_CALIB_FILE",
    "StereoFolderSource",
    "StereoFrameTask",
    "StereoParams",
    "compute_stereo_frame",
    "disparity_sgbm",
    "disparity_to_points",
    "open_stereo_folder",
    "read_kitti_left_extrinsic",
    "read_kitti_stereo_calib",
]

KITTI_CALIB_FILE = "calib.txt"
_PAIR_FOLDERS = (("image_2", "image_3"), ("left", "right"))
_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}
SgbmMode = Literal["sgbm", "hh", "sgbm_3way", "hh4"]


@dataclass(frozen=True)
class StereoParams:
    """Parameters of ``cv2.StereoSGBM`` (matching on greyscale images) and of the depth cutoffs.

    Parameters
    ----------
    min_disparity : int, default=0
        Smallest disparity searched, pixels.
    num_disparities : int, default=128
        Width of the disparity search range, pixels; a positive multiple of 16.
    block_size : int, default=5
        Matched block size, pixels; odd, in 1..255.
    p1, p2 : int, optional
        Smoothness penalties for disparity changes of 1 and of more than 1; None gives the
        OpenCV-recommended ``8 * block_size**2`` and ``32 * block_size**2``. ``p2 > p1``.
    uniqueness_ratio : int, default=10
        Percent margin by which the best match must beat the second best.
    speckle_window_size : int, default=100
        Largest speckle (connected region, pixels) removed as noise; 0 disables the filter.
    speckle_range : int, default=2
        Largest disparity variation inside a connected region, pixels (OpenCV multiplies by 16).
    disp12_max_diff : int, default=1
        Largest left-right consistency difference, pixels; negative disables the check.
    pre_filter_cap : int, default=63
        Clipping of the prefiltered image derivatives.
    mode : {"sgbm", "hh", "sgbm_3way", "hh4"}, default="sgbm_3way"
        OpenCV's algorithm variant ("sgbm_3way": faster, similar quality on KITTI).
    min_disparity_px : float, default=1.0
        Disparities below this (pixels) are treated as invalid (far, unreliable points).
    max_depth_m : float, optional
        Points farther than this along the optical axis (metres) become NaN; None keeps all.
    """

    min_disparity: int = 0
    num_disparities: int = 128
    block_size: int = 5
    p1: int | None = None
    p2: int | None = None
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    mode: SgbmMode = "sgbm_3way"
    min_disparity_px: float = 1.0
    max_depth_m: float | None = None

    def __post_init__(self) -> None:
        problems = [
            f"{name} must be an integer, got {value!r}"
            for name, value in vars(self).items()
            if name not in ("p1", "p2", "mode", "min_disparity_px", "max_depth_m")
            and (isinstance(value, bool) or not isinstance(value, int))
        ]
        if not problems:
            if self.num_disparities <= 0 or self.num_disparities % 16:
                problems.append(
                    f"num_disparities must be a positive multiple of 16, got {self.num_disparities}"
                )
            if not (1 <= self.block_size <= 255 and self.block_size % 2 == 1):
                problems.append(f"block_size must be odd in 1..255, got {self.block_size}")
            for name in ("uniqueness_ratio", "speckle_window_size", "speckle_range"):
                if getattr(self, name) < 0:
                    problems.append(f"{name} must be >= 0, got {getattr(self, name)}")
            p1, p2 = self.penalties
            if not 0 <= p1 < p2:
                problems.append(f"need 0 <= p1 < p2, got p1={p1}, p2={p2}")
        if self.mode not in _MODES:
            problems.append(f"mode must be one of {sorted(_MODES)}, got {self.mode!r}")
        if not (math.isfinite(self.min_disparity_px) and self.min_disparity_px > 0):
            problems.append(f"min_disparity_px must be > 0, got {self.min_disparity_px!r}")
        if self.max_depth_m is not None and not (
            math.isfinite(self.max_depth_m) and self.max_depth_m > 0
        ):
            problems.append(f"max_depth_m must be > 0, got {self.max_depth_m!r}")
        if problems:
            raise ValueError(f"StereoParams: {'; '.join(problems)}")

    @property
    def penalties(self) -> tuple[int, int]:
        """``(p1, p2)`` with the block-size defaults filled in."""
        area = self.block_size * self.block_size
        p1 = 8 * area if self.p1 is None else self.p1
        p2 = 32 * area if self.p2 is None else self.p2
        for value in (p1, p2):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"StereoParams.p1 and p2 must be integers, got {value!r}")
        return p1, p2


def _grey(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    if image.ndim == 2:
        return image
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), dtype=np.uint8)


def disparity_sgbm(
    left: npt.ArrayLike, right: npt.ArrayLike, params: StereoParams | None = None
) -> npt.NDArray[np.float32]:
    """Disparity of a rectified pair by semi-global block matching.

    Parameters
    ----------
    left, right : array-like of shape (H, W) or (H, W, 3), uint8
        Rectified images (colour ones are converted to grey; channel order does not matter much).
    params : StereoParams, optional
        Defaults to ``StereoParams()``.

    Returns
    -------
    ndarray of shape (H, W), float32
        Disparity in pixels (sub-pixel, left image coordinates: ``u_right = u_left - d``); NaN
        where no match was found (including the leftmost ``min_disparity + num_disparities``
        columns).
    """
    params = StereoParams() if params is None else params
    lhs, rhs = np.asarray(left), np.asarray(right)
    if lhs.dtype != np.uint8 or rhs.dtype != np.uint8:
        raise ValueError(f"stereo images must be uint8, got {lhs.dtype} and {rhs.dtype}")
    if lhs.shape != rhs.shape or lhs.ndim not in (2, 3):
        raise ValueError(
            f"stereo images must have the same (H, W[, 3]) shape: {lhs.shape}, {rhs.shape}"
        )
    p1, p2 = params.penalties
    matcher = cv2.StereoSGBM.create(
        minDisparity=params.min_disparity,
        numDisparities=params.num_disparities,
        blockSize=params.block_size,
        P1=p1,
        P2=p2,
        disp12MaxDiff=params.disp12_max_diff,
        preFilterCap=params.pre_filter_cap,
        uniquenessRatio=params.uniqueness_ratio,
        speckleWindowSize=params.speckle_window_size,
        speckleRange=params.speckle_range,
        mode=_MODES[params.mode],
    )
    fixed = matcher.compute(_grey(lhs), _grey(rhs))  # int16, 4 fractional bits
    disparity = fixed.astype(np.float32) / np.float32(16.0)
    disparity[fixed < params.min_disparity * 16] = np.nan
    return disparity


def disparity_to_points(
    disparity: npt.ArrayLike,
    calibration: Calibration,
    *,
    min_disparity_px: float = 1.0,
    max_depth_m: float | None = None,
) -> npt.NDArray[np.float32]:
    """Organized cloud of a disparity image, in our camera frame (x forward, y left, z up).

    ``z_opt = fx * baseline / d``; ``x_opt = (u - cx) z / fx``; ``y_opt = (v - cy) z / fy``.

    Parameters
    ----------
    disparity : array-like of shape (H, W)
        Pixels; NaN or below ``min_disparity_px`` is invalid.
    calibration : Calibration
        Left-camera intrinsics and baseline (metres); image size (W, H).
    min_disparity_px : float, default=1.0
        Smallest valid disparity, pixels, > 0.
    max_depth_m : float, optional
        Depth cutoff along the optical axis, metres.

    Returns
    -------
    ndarray of shape (H, W, 3), float32
        Metres, NaN where invalid.
    """
    d = np.asarray(disparity, dtype=np.float32)
    if not min_disparity_px > 0:
        raise ValueError(f"min_disparity_px must be > 0, got {min_disparity_px!r}")
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.float32(calibration.fx_px * calibration.baseline_m) / d
    depth[~(d >= np.float32(min_disparity_px))] = np.nan
    return depth_to_points(depth, calibration, max_depth_m=max_depth_m)


# --------------------------------------------------------------------------------------------
# KITTI calibration
# --------------------------------------------------------------------------------------------


def _read_kitti_projections(path: Path) -> dict[str, npt.NDArray[np.float64]]:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: missing KITTI calibration file")
    found: dict[str, npt.NDArray[np.float64]] = {}
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read calibration as text ({exc})") from exc
    for number, line in enumerate(lines, start=1):
        key, sep, rest = line.partition(":")
        if not sep or key.strip() not in ("P2", "P3"):
            continue
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{path}, line {number}: not a number ({exc})") from exc
        if values.size != 12 or not np.all(np.isfinite(values)):
            raise ValueError(f"{path}, line {number}: {key.strip()} needs 12 finite values")
        found[key.strip()] = values.reshape(3, 4)
    missing = [k for k in ("P2", "P3") if k not in found]
    if missing:
        raise ValueError(f"{path}: missing projection matrix line(s) {', '.join(missing)}")
    p2, p3 = found["P2"], found["P3"]
    if not np.allclose(p2[:, :3], p3[:, :3], rtol=1e-6, atol=1e-6):
        raise ValueError(f"{path}: P2 and P3 have different intrinsics (not a rectified pair)")
    if p2[0, 0] <= 0 or p2[1, 1] <= 0:
        raise ValueError(f"{path}: P2 focal lengths must be > 0")
    return found


def read_kitti_stereo_calib(
    path: Path, *, image_width_px: int, image_height_px: int
) -> Calibration:
    """Calibration of the KITTI colour pair (cameras 2 and 3) from an odometry ``calib.txt``.

    ``fx = P2[0,0]``, ``fy = P2[1,1]``, ``cx = P2[0,2]``, ``cy = P2[1,2]``, baseline
    ``(P2[0,3] - P3[0,3]) / P2[0,0]`` metres (0.532 m on KITTI). The file has no image size, so
    it is passed in (from the images).

    Raises
    ------
    ValueError
        Naming the file: missing file, missing or malformed ``P2``/``P3``, different intrinsics,
        non-positive focal length or baseline.
    """
    path = Path(path)
    proj = _read_kitti_projections(path)
    p2, p3 = proj["P2"], proj["P3"]
    baseline_m = float((p2[0, 3] - p3[0, 3]) / p2[0, 0])
    if baseline_m <= 0:
        raise ValueError(f"{path}: baseline from P2, P3 must be > 0, got {baseline_m} m")
    try:
        return Calibration(
            fx_px=float(p2[0, 0]),
            fy_px=float(p2[1, 1]),
            cx_px=float(p2[0, 2]),
            cy_px=float(p2[1, 2]),
            image_width_px=int(image_width_px),
            image_height_px=int(image_height_px),
            baseline_m=baseline_m,
        )
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def read_kitti_left_extrinsic(path: Path) -> npt.NDArray[np.float64]:
    """``T_cam0_cam2`` (4 x 4, our camera axes): pose of colour camera 2 in camera 0's frame.

    From ``P2 = K [I | t]``: camera 2's centre is ``-t`` in camera 0's (rectified, optical) frame.
    Right-multiply KITTI camera-0 poses by it to get camera-2 poses.
    """
    p2 = _read_kitti_projections(Path(path))["P2"]
    t_opt = np.linalg.solve(p2[:, :3], p2[:, 3])
    out = np.eye(4)
    out[:3, 3] = OPT_TO_CAM @ -t_opt
    return out


# --------------------------------------------------------------------------------------------
# Frames and the folder source
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StereoFrameTask:
    """Everything needed to compute one stereo frame in a worker process (picklable).

    Parameters
    ----------
    left_path, right_path : Path
        Rectified images of the pair.
    calibration : Calibration
        Left-camera intrinsics and baseline; the images must be of its size.
    params : StereoParams
    """

    left_path: Path
    right_path: Path
    calibration: Calibration
    params: StereoParams = field(default_factory=StereoParams)


def compute_stereo_frame(task: StereoFrameTask) -> Frame:
    """Match one pair into a :class:`Frame` (organized points, left-image RGB colours).

    Module level so that it can be sent to ``Executor.map(compute_stereo_frame, tasks)``.
    """
    cal = task.calibration
    hw = (cal.image_height_px, cal.image_width_px)
    left = read_color_image(task.left_path, image_hw=hw)
    right = read_color_image(task.right_path, image_hw=hw)
    disparity = disparity_sgbm(left, right, task.params)
    points = disparity_to_points(
        disparity,
        cal,
        min_disparity_px=task.params.min_disparity_px,
        max_depth_m=task.params.max_depth_m,
    )
    return Frame(points=points, colors=left)


@dataclass(frozen=True, eq=False)
class StereoFolderSource:
    """A stereo folder (see the module docstring) opened for ingest; pairs are matched lazily.

    Build with :func:`open_stereo_folder`. Implements
    :class:`~pipeline.ingest.source.SequenceSource`.
    """

    root: Path
    calibration: Calibration
    timestamps_s: npt.NDArray[np.float64]
    poses: npt.NDArray[np.float64]
    left_paths: tuple[Path, ...]
    right_paths: tuple[Path, ...]
    params: StereoParams = field(default_factory=StereoParams)
    format: str = "stereo"

    def __len__(self) -> int:
        return len(self.left_paths)

    def check_limits(self, limits: IngestLimits) -> None:
        """One point per left-image pixel: limits from the image headers (no image decoded)."""
        check_image_frames(self.root, self.left_paths, limits, with_colors=True)

    def frame_task(self, index: int) -> StereoFrameTask:
        """The picklable work item of frame ``index`` (for ``Executor.map(compute_stereo_frame, ...)``)."""
        if not 0 <= index < len(self.left_paths):
            raise IndexError(f"frame index {index} out of range 0..{len(self.left_paths) - 1}")
        return StereoFrameTask(
            self.left_paths[index], self.right_paths[index], self.calibration, self.params
        )

    def load_frame(self, index: int) -> Frame:
        """Frame ``index``: organized float32 points in the left camera frame, NaN where invalid."""
        return compute_stereo_frame(self.frame_task(index))


def _image_size(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{path}: unreadable image")
    return int(image.shape[1]), int(image.shape[0])


def open_stereo_folder(
    root: Path,
    *,
    params: StereoParams | None = None,
    pose_convention: Literal["camera", "optical"] = "camera",
    rate_hz: float = 10.0,
) -> StereoFolderSource:
    """Open and validate a stereo folder (images are listed; only the first is read, for its size).

    Parameters
    ----------
    root : Path
        The folder.
    params : StereoParams, optional
        Matching parameters; defaults to ``StereoParams()``.
    pose_convention : {"camera", "optical"}, default="camera"
        Camera axes of a TUM-format ``poses.txt`` (``"camera"``: ours / the paper's). KITTI-format
        poses are always optical.
    rate_hz : float, default=10.0
        Frame rate for KITTI-format poses without ``times.txt``.

    Raises
    ------
    ValueError
        Naming the file: missing folder, image folders, calibration or poses; left/right names
        that differ; image/pose count mismatch; malformed calibration or poses.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a stereo folder (no such directory)")
    pair = next(((lf, rf) for lf, rf in _PAIR_FOLDERS if (root / lf).is_dir()), None)
    if pair is None:
        raise ValueError(f"{root}: no stereo image folders (image_2/ + image_3/ or left/ + right/)")
    lefts, rights = list_image_files(root / pair[0]), list_image_files(root / pair[1])
    if [p.name for p in lefts] != [p.name for p in rights]:
        only = sorted({p.name for p in lefts} ^ {p.name for p in rights})
        raise ValueError(
            f"{root / pair[1]}: right image names differ from {root / pair[0]} "
            f"({len(lefts)} left, {len(rights)} right; unmatched: {', '.join(only[:5]) or 'order'})"
        )
    kitti_calib = root / KITTI_CALIB_FILE
    if kitti_calib.is_file():
        width, height = _image_size(lefts[0])
        calibration = read_kitti_stereo_calib(
            kitti_calib, image_width_px=width, image_height_px=height
        )
    elif (root / CALIBRATION_FILE).is_file():
        calibration = read_calibration(root / CALIBRATION_FILE)
    else:
        raise ValueError(f"{root}: missing calibration ({KITTI_CALIB_FILE} or {CALIBRATION_FILE})")
    timestamps, poses = read_folder_poses(
        root, POSES_FILE, tum_convention=pose_convention, rate_hz=rate_hz
    )
    if len(timestamps) != len(lefts):
        raise ValueError(
            f"{root / POSES_FILE}: {len(timestamps)} poses but {root / pair[0]} has "
            f"{len(lefts)} images"
        )
    if kitti_calib.is_file() and detect_pose_format(root / POSES_FILE) == "kitti":
        poses = poses @ read_kitti_left_extrinsic(kitti_calib)
    return StereoFolderSource(
        root, calibration, timestamps, poses, lefts, rights, params or StereoParams()
    )
