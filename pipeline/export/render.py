"""``image_2`` for recordings without a left image: a depth rendering of the exported scan.

KITTI tools (OpenPCDet's ``create_kitti_infos``, ``get_image_shape``) need ``image_2/NNNNNN.png``
for every frame; they read its size, and the points' projection through ``P2`` must fall into
it. When a recording has no left image (analytic simulation, point files, bags), the export
writes :func:`render_depth_png` of the frame's exported scan instead: an RGB image of the
calibrated size in which each pixel a point projects to (``u = cx - fx * y / x``,
``v = cy - fy * z / x``, rounded to the nearest pixel; the nearest point wins) is coloured by that
point's forward distance ``x`` (OpenCV's TURBO colour map, red near, blue at
:data:`DEPTH_RANGE_M` and beyond), and every other pixel is black.
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from pipeline.io.sequence.records import Calibration

__all__ = ["DEPTH_RANGE_M", "MIN_DEPTH_M", "png_size", "render_depth_image", "render_depth_png"]

#: Forward distance (m) of the colour map's far end.
DEPTH_RANGE_M = 20.0
#: Points nearer than this (m) in front of the camera are not drawn (KITTI's 0.1 m image plane).
MIN_DEPTH_M = 0.1
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def render_depth_image(points: npt.ArrayLike, calibration: Calibration) -> npt.NDArray[np.uint8]:
    """Depth colouring of camera-frame points, shape (image_height_px, image_width_px, 3) RGB.

    Parameters
    ----------
    points : array-like of shape (N, >= 3)
        Camera-frame ``x y z`` (m; x forward, y left, z up) in the first three columns (a sparse
        scan's intensity column is ignored); non-finite rows are skipped.
    calibration : Calibration
        The rectified left camera: intrinsics (px) and image size (px).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must have shape (N, >= 3), got {pts.shape}")
    c = calibration
    width, height = c.image_width_px, c.image_height_px
    image = np.zeros((height, width, 3), dtype=np.uint8)
    xyz = pts[:, :3]
    xyz = xyz[np.all(np.isfinite(xyz), axis=1) & (xyz[:, 0] >= MIN_DEPTH_M)]
    if len(xyz) == 0:
        return image
    x, y, z = xyz.T
    u = np.rint(c.cx_px - c.fx_px * y / x)
    v = np.rint(c.cy_px - c.fy_px * z / x)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    x, u, v = x[inside], u[inside].astype(np.int64), v[inside].astype(np.int64)
    depth = np.full(height * width, np.inf)
    np.minimum.at(depth, v * width + u, x)  # z-buffer: the nearest point of each pixel
    pixel = np.flatnonzero(np.isfinite(depth))
    shade = np.rint(255 * np.clip(1 - depth[pixel] / DEPTH_RANGE_M, 0, 1)).astype(np.uint8)
    rgb = cv2.applyColorMap(shade.reshape(-1, 1), cv2.COLORMAP_TURBO)[:, 0, ::-1]  # BGR -> RGB
    image.reshape(-1, 3)[pixel] = rgb
    return image


def render_depth_png(points: npt.ArrayLike, calibration: Calibration) -> bytes:
    """:func:`render_depth_image` encoded as PNG bytes (deterministic for the same input)."""
    image = render_depth_image(points, calibration)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
    if not ok:
        raise ValueError("OpenCV could not encode the rendered image as PNG")
    return bytes(data.tobytes())


def png_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` (px) from a PNG file's header; ``ValueError`` if it is not a PNG."""
    path = Path(path)
    with path.open("rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError(f"{path} is not a PNG image")
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)
