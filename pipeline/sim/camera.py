"""Simulated stereo camera: intrinsics (ZED 2 HD720 defaults), pixel rays and projection.

Camera frame: x forward, y left, z up (metres). Pixel ``(u, v)`` (column, row; integer
coordinates at pixel centres, as in OpenCV) looks along ``(1, -(u - cx) / fx, -(v - cy) / fy)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.io.sequence.folder import Calibration


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the left camera of a rectified stereo pair.

    Defaults are a Stereolabs ZED 2 at HD720.

    Parameters
    ----------
    width_px, height_px : int, default=1280, 720
        Image size in pixels, > 0.
    fx_px, fy_px : float, default=528.0
        Focal lengths in pixels, > 0.
    cx_px, cy_px : float, default=633.0, 373.0
        Principal point in pixels.
    baseline_m : float, default=0.12
        Stereo baseline in metres, > 0.
    fps_hz : float, default=60.0
        Frame rate in frames per second, > 0.
    """

    width_px: int = 1280
    height_px: int = 720
    fx_px: float = 528.0
    fy_px: float = 528.0
    cx_px: float = 633.0
    cy_px: float = 373.0
    baseline_m: float = 0.12
    fps_hz: float = 60.0

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        for name in ("fx_px", "fy_px", "cx_px", "cy_px", "baseline_m", "fps_hz"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        for name in ("fx_px", "fy_px", "baseline_m", "fps_hz"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")

    @property
    def focal_baseline_px_m(self) -> float:
        """``fx * baseline`` in pixel-metres: disparity (px) = this / depth (m)."""
        return self.fx_px * self.baseline_m

    def resized(self, width_px: int, height_px: int) -> CameraIntrinsics:
        """Same camera at another resolution (focal lengths and principal point scaled)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return CameraIntrinsics(
            width_px=width_px,
            height_px=height_px,
            fx_px=self.fx_px * sx,
            fy_px=self.fy_px * sy,
            cx_px=(self.cx_px + 0.5) * sx - 0.5,
            cy_px=(self.cy_px + 0.5) * sy - 0.5,
            baseline_m=self.baseline_m,
            fps_hz=self.fps_hz,
        )

    def to_calibration(self) -> Calibration:
        """The ``calibration.yaml`` record of this camera."""
        return Calibration(
            fx_px=float(self.fx_px),
            fy_px=float(self.fy_px),
            cx_px=float(self.cx_px),
            cy_px=float(self.cy_px),
            image_width_px=self.width_px,
            image_height_px=self.height_px,
            baseline_m=float(self.baseline_m),
        )


def zed2_hd720() -> CameraIntrinsics:
    """ZED 2 at HD720: 1280 x 720, fx = fy = 528, cx = 633, cy = 373, baseline 0.12 m, 60 fps."""
    return CameraIntrinsics()


def pixel_rays(intrinsics: CameraIntrinsics) -> npt.NDArray[np.float32]:
    """Ray direction of every pixel in the camera frame, scaled to unit forward component.

    Because ``ray[..., 0] == 1``, a point at ray parameter ``t`` has depth ``t``.

    Returns
    -------
    ndarray of shape (height_px, width_px, 3), float32
    """
    u = np.arange(intrinsics.width_px, dtype=np.float64)
    v = np.arange(intrinsics.height_px, dtype=np.float64)
    rays = np.empty((intrinsics.height_px, intrinsics.width_px, 3), dtype=np.float32)
    rays[..., 0] = 1.0
    rays[..., 1] = (-(u - intrinsics.cx_px) / intrinsics.fx_px)[None, :]
    rays[..., 2] = (-(v - intrinsics.cy_px) / intrinsics.fy_px)[:, None]
    return rays


def project_points(
    points_cam: npt.ArrayLike, intrinsics: CameraIntrinsics
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Project camera-frame points (..., 3) to pixel coordinates ``(u, v)`` (each (...,)).

    Points with non-positive forward coordinate give non-finite results.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.cx_px - intrinsics.fx_px * p[..., 1] / p[..., 0]
        v = intrinsics.cy_px - intrinsics.fy_px * p[..., 2] / p[..., 0]
    return u, v
