"""KITTI object-detection format: ``label_2`` text, ``calib`` text and ``velodyne`` binaries.

Labels hold boxes in the rectified camera frame of camera 0 (x right, y down, z forward): ``h w l``
(m), bottom centre ``x y z`` (m) and ``ry`` (rad, about +y); ``bbox`` is the 2-D box in image 2
(px). Our boxes (:class:`~pipeline.geometry.boxes.Box3D`, camera frame x forward, y left, z up)
become labels only through :func:`label_from_box`, which uses the conversions of
:mod:`pipeline.geometry.boxes`. Our "velodyne" files hold the sparsified stereo cloud in our camera
frame, which has KITTI's velodyne axes (x forward, y left, z up), so ``Tr_velo_to_cam`` is the bare
axis change :data:`~pipeline.geometry.boxes.CAM_TO_KITTI`.

Every reader raises ``ValueError`` naming the file (and line); every writer writes atomically and
durably (:func:`pipeline.store.atomic.write_atomic`: a temporary file beside the target, fsynced,
renamed into place, the directory fsynced).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pipeline.geometry.boxes import (
    CAM_TO_KITTI,
    Box3D,
    KittiBox,
    kitti_corners,
    project_box_2d,
    to_kitti,
    to_kitti_upright,
)
from pipeline.store.atomic import write_atomic

__all__ = [
    "CALIB_KEYS",
    "KittiCalib",
    "KittiLabel",
    "calib_from_intrinsics",
    "format_label_line",
    "label_from_box",
    "parse_label_line",
    "read_calib_file",
    "read_label_file",
    "read_velodyne",
    "write_calib_file",
    "write_label_file",
    "write_velodyne",
]

FloatArray = npt.NDArray[np.float64]

#: Calibration keys in file order, with their matrix shapes.
CALIB_KEYS: tuple[tuple[str, tuple[int, int]], ...] = (
    ("P0", (3, 4)),
    ("P1", (3, 4)),
    ("P2", (3, 4)),
    ("P3", (3, 4)),
    ("R0_rect", (3, 3)),
    ("Tr_velo_to_cam", (3, 4)),
    ("Tr_imu_to_velo", (3, 4)),
)
# Names used by the KITTI tracking / raw calibration files for the same matrices.
_CALIB_ALIASES = {"R_rect": "R0_rect", "Tr_velo_cam": "Tr_velo_to_cam", "Tr_imu_velo": "Tr_imu_to_velo"}  # fmt: skip


@dataclass(frozen=True)
class KittiLabel:
    """One object line of a KITTI ``label_2`` file (or of a detection result with ``score``).

    Parameters
    ----------
    type : str
        Class name without whitespace (``"Car"``, ``"Tree"``, ``"DontCare"``, ...).
    truncated : float
        Fraction of the object outside the image, 0..1 (``-1`` for DontCare).
    occluded : int
        0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (``-1`` for DontCare).
    alpha : float
        Observation angle (rad), ``ry - atan2(x, z)``.
    bbox : tuple of 4 floats
        2-D box ``(x1, y1, x2, y2)`` in image 2 (px, 0-based).
    h, w, l : float
        Box height, width, length (m).
    x, y, z : float
        Bottom centre (m) in the rectified camera frame.
    ry : float
        Rotation about the camera's +y axis (rad).
    score : float or None, default=None
        Detection confidence; None for ground truth (15-field line).
    """

    type: str
    truncated: float
    occluded: int
    alpha: float
    bbox: tuple[float, float, float, float]
    h: float
    w: float
    l: float  # noqa: E741  (KITTI's name)
    x: float
    y: float
    z: float
    ry: float
    score: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.type, str) or not self.type or any(c.isspace() for c in self.type):
            raise ValueError(f"type must be a non-empty name without spaces, got {self.type!r}")
        if not isinstance(self.occluded, int) or isinstance(self.occluded, bool):
            raise ValueError(f"occluded must be an int, got {self.occluded!r}")
        if self.occluded not in (-1, 0, 1, 2, 3):
            raise ValueError(f"occluded must be -1 (DontCare) or 0..3, got {self.occluded}")
        if len(self.bbox) != 4:
            raise ValueError(f"bbox must have 4 values (x1 y1 x2 y2), got {self.bbox!r}")
        object.__setattr__(self, "bbox", tuple(float(v) for v in self.bbox))
        values = [self.truncated, self.alpha, *self.bbox, self.h, self.w, self.l, self.x, self.y]
        values += [self.z, self.ry] + ([] if self.score is None else [self.score])
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"label values must be finite, got {values}")

    @property
    def kitti_box(self) -> KittiBox:
        """The 3-D box as a :class:`~pipeline.geometry.boxes.KittiBox`."""
        return KittiBox(self.h, self.w, self.l, self.x, self.y, self.z, self.ry)


def format_label_line(label: KittiLabel) -> str:
    """One label line (no newline): KITTI's ``%.2f`` for every float, ``%d`` for ``occluded``.

    A ``score`` is appended as a 16th field with ``%.4f``.
    """
    floats = (label.alpha, *label.bbox, label.h, label.w, label.l, label.x, label.y, label.z)
    text = f"{label.type} {label.truncated:.2f} {label.occluded:d} "
    text += " ".join(f"{v:.2f}" for v in (*floats, label.ry))
    if label.score is not None:
        text += f" {label.score:.4f}"
    return text


def parse_label_line(line: str, *, where: str = "label line") -> KittiLabel:
    """Parse one label line of 15 fields (ground truth) or 16 (with score).

    ``where`` names the line in error messages (e.g. ``"000001.txt line 3"``).
    """
    parts = line.split()
    if len(parts) not in (15, 16):
        raise ValueError(f"{where}: expected 15 or 16 fields, got {len(parts)}: {line.strip()!r}")
    try:
        v = [float(p) for p in parts[1:]]
        occluded_f = v[1]
        if occluded_f != int(occluded_f):
            raise ValueError(f"occluded must be an integer, got {parts[2]!r}")
        return KittiLabel(
            type=parts[0], truncated=v[0], occluded=int(occluded_f), alpha=v[2],
            bbox=(v[3], v[4], v[5], v[6]), h=v[7], w=v[8], l=v[9], x=v[10], y=v[11], z=v[12],
            ry=v[13], score=v[14] if len(v) == 15 else None,
        )  # fmt: skip
    except (ValueError, OverflowError) as exc:
        raise ValueError(f"{where}: {exc}: {line.strip()!r}") from exc


def write_label_file(path: Path, labels: Iterable[KittiLabel], *, durable: bool = True) -> Path:
    """Write a ``label_2`` file, one line per label (an empty file for no objects).

    ``durable=False``: no fsync, for files staged in a tree synced as a whole
    (:func:`pipeline.store.atomic.sync_tree`)."""
    text = "".join(format_label_line(label) + "\n" for label in labels)
    return write_atomic(Path(path), text.encode("utf-8"), durable=durable)


def read_label_file(path: Path) -> list[KittiLabel]:
    """Read a ``label_2`` (or detection result) file; blank lines are skipped."""
    path = Path(path)
    labels = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            labels.append(parse_label_line(line, where=f"{path} line {number}"))
    return labels


@dataclass(frozen=True, eq=False)
class KittiCalib:
    """A KITTI object ``calib`` file; equality compares the matrices exactly.

    Parameters
    ----------
    P0, P1, P2, P3 : array-like of shape (3, 4)
        Projection matrices of cameras 0..3 from the rectified camera-0 frame (px). Labels'
        2-D boxes are in image 2, projected with ``P2``.
    R0_rect : array-like of shape (3, 3)
        Rectifying rotation of camera 0.
    Tr_velo_to_cam : array-like of shape (3, 4)
        Velodyne frame to (unrectified) camera-0 frame, ``[R | t]`` (m); a velodyne point ``p``
        is at ``R0_rect @ (R p + t)`` in the rectified frame.
    Tr_imu_to_velo : array-like of shape (3, 4)
        IMU frame to velodyne frame, ``[R | t]`` (m).
    """

    P0: FloatArray
    P1: FloatArray
    P2: FloatArray
    P3: FloatArray
    R0_rect: FloatArray
    Tr_velo_to_cam: FloatArray
    Tr_imu_to_velo: FloatArray

    def __post_init__(self) -> None:
        for key, shape in CALIB_KEYS:
            value = np.array(getattr(self, key), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"{key} must have shape {shape}, got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"{key} contains NaN or inf")
            value.flags.writeable = False
            object.__setattr__(self, key, value)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, KittiCalib):
            return NotImplemented
        return all(np.array_equal(getattr(self, k), getattr(other, k)) for k, _ in CALIB_KEYS)

    __hash__ = None  # type: ignore[assignment]  # arrays are unhashable; equality is by value

    def velo_to_rect(self, points: npt.ArrayLike) -> FloatArray:
        """(N, 3) velodyne points to the rectified camera-0 frame: ``R0_rect (R p + t)``."""
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        cam = pts @ self.Tr_velo_to_cam[:, :3].T + self.Tr_velo_to_cam[:, 3]
        return np.asarray(cam @ self.R0_rect.T, dtype=np.float64)


def write_calib_file(path: Path, calib: KittiCalib, *, durable: bool = True) -> Path:
    """Write a ``calib`` file: ``P0:`` .. ``P3:``, ``R0_rect:``, ``Tr_velo_to_cam:``,
    ``Tr_imu_to_velo:`` lines of 12 / 9 / 12 / 12 row-major values in ``%.12e``
    (``durable`` as for :func:`write_label_file`)."""
    text = "".join(
        f"{key}: " + " ".join(f"{v:.12e}" for v in getattr(calib, key).reshape(-1)) + "\n"
        for key, _ in CALIB_KEYS
    )
    return write_atomic(Path(path), text.encode("utf-8"), durable=durable)


def read_calib_file(path: Path) -> KittiCalib:
    """Read a ``calib`` file; also accepts ``R_rect``, ``Tr_velo_cam``, ``Tr_imu_velo`` names.

    Unknown keys are ignored; a missing or repeated key or a wrong value count is an error.
    """
    path = Path(path)
    shapes = dict(CALIB_KEYS)
    found: dict[str, FloatArray] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path} line {number}"
        key, sep, rest = line.partition(":")
        key = _CALIB_ALIASES.get(key.strip(), key.strip())
        if not sep:
            raise ValueError(f"{where}: expected 'KEY: values', got {line.strip()!r}")
        if key not in shapes:
            continue
        if key in found:
            raise ValueError(f"{where}: {key} given twice")
        try:
            values = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{where}: {key}: {exc}") from exc
        shape = shapes[key]
        if values.size != shape[0] * shape[1]:
            raise ValueError(
                f"{where}: {key} needs {shape[0] * shape[1]} values, got {values.size}"
            )
        found[key] = values.reshape(shape)
    missing = [key for key, _ in CALIB_KEYS if key not in found]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}")
    try:
        return KittiCalib(**found)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def calib_from_intrinsics(
    fx: float, fy: float, cx: float, cy: float, baseline_m: float
) -> KittiCalib:
    """KITTI calibration for our rectified stereo camera (left = camera 2 = camera 0).

    ``P2 = P0 = K [I | 0]``, ``P3 = P1 = K [I | (-B, 0, 0)]`` (so ``P3[0, 3] = -fx B``),
    ``R0_rect = I``, ``Tr_velo_to_cam = [CAM_TO_KITTI | 0]`` (our camera frame, x forward, y left,
    z up, plays the velodyne frame) and ``Tr_imu_to_velo = [I | 0]``.

    Parameters
    ----------
    fx, fy, cx, cy : float
        Focal lengths (px, > 0) and principal point (px) of the rectified left image.
    baseline_m : float
        Stereo baseline (m), > 0.
    """
    for name, value in (("fx", fx), ("fy", fy), ("baseline_m", baseline_m)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value}")
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise ValueError(f"principal point must be finite, got {(cx, cy)}")
    k = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    p2 = np.hstack([k, np.zeros((3, 1))])
    p3 = p2.copy()
    p3[0, 3] = -fx * baseline_m
    eye34 = np.hstack([np.eye(3), np.zeros((3, 1))])
    velo = np.hstack([CAM_TO_KITTI, np.zeros((3, 1))])
    return KittiCalib(
        P0=p2, P1=p3, P2=p2, P3=p3, R0_rect=np.eye(3), Tr_velo_to_cam=velo, Tr_imu_to_velo=eye34
    )


def write_velodyne(path: Path, points_xyzi: npt.ArrayLike, *, durable: bool = True) -> Path:
    """Write an (N, 4) ``[x y z intensity]`` cloud as little-endian float32 (KITTI ``.bin``).

    Values must be finite (drop NaN rows first); float64 input is cast to float32
    (``durable`` as for :func:`write_label_file`).
    """
    pts = np.asarray(points_xyzi)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must have shape (N, 4) [x y z intensity], got {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number) or not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite numbers (drop NaN rows before writing)")
    data = np.ascontiguousarray(pts, dtype="<f4").tobytes()
    return write_atomic(Path(path), data, durable=durable)


def read_velodyne(path: Path) -> npt.NDArray[np.float32]:
    """Read a KITTI ``.bin`` cloud: (N, 4) float32 ``[x y z intensity]``."""
    path = Path(path)
    raw = path.read_bytes()
    if len(raw) % 16:
        raise ValueError(f"{path}: size {len(raw)} bytes is not a multiple of 16 (4 float32)")
    return np.frombuffer(raw, dtype="<f4").astype(np.float32).reshape(-1, 4)


def _area(box: tuple[float, float, float, float]) -> float:
    return max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)


def label_from_box(
    box: Box3D,
    calib: KittiCalib,
    image_wh: tuple[int, int],
    type: str = "Tree",
    *,
    occluded: int = 0,
    score: float | None = None,
    upright: bool = False,
) -> KittiLabel | None:
    """A KITTI label for a box in our camera frame, with its 2-D box projected through ``P2``.

    The 3-D box goes through :func:`~pipeline.geometry.boxes.to_kitti` (or, with ``upright``,
    :func:`~pipeline.geometry.boxes.to_kitti_upright`: the same box written with ``ry = 0``,
    ``l = dy``, ``w = dx``, for boxes without a heading such as tree trunks); its 8 corners are
    projected with ``calib.P2`` (corners within 0.1 m of the image plane or behind it are
    skipped). ``bbox`` is that 2-D box clipped to ``[0, W - 1] x [0, H - 1]``; ``truncated`` is the
    fraction of the unclipped 2-D box's area outside the image; ``alpha`` is
    :attr:`~pipeline.geometry.boxes.KittiBox.alpha`.

    Parameters
    ----------
    box : Box3D
        Box in our camera frame (x forward, y left, z up), which is the calibration's velodyne
        frame.
    calib : KittiCalib
        Needs ``R0_rect @ Tr_velo_to_cam == [CAM_TO_KITTI | 0]``, as from
        :func:`calib_from_intrinsics`; anything else raises ``ValueError``.
    image_wh : tuple of int
        Image size ``(width, height)`` (px).
    type : str, default="Tree"
    occluded : int, default=0
        KITTI occlusion state; 0 as we do not know occlusion.
    score : float or None, default=None
    upright : bool, default=False
        The box has no heading (an upright cylinder: ``box.yaw`` must be 0): write ``ry = 0``.
        Without it ``ry = -yaw - pi/2``, the KITTI heading of the box's ``dx`` axis.

    Returns
    -------
    KittiLabel or None
        None when the box is entirely behind the camera or its 2-D box misses the image.
    """
    velo = calib.R0_rect @ calib.Tr_velo_to_cam
    if not np.allclose(velo, np.hstack([CAM_TO_KITTI, np.zeros((3, 1))]), atol=1e-9):
        raise ValueError(
            "label_from_box needs a calibration whose velodyne frame is our camera frame "
            "(R0_rect @ Tr_velo_to_cam == [CAM_TO_KITTI | 0]), e.g. from calib_from_intrinsics"
        )
    width, height = image_wh
    if width < 1 or height < 1:
        raise ValueError(f"image_wh must be positive, got {image_wh}")
    kitti = to_kitti_upright(box) if upright else to_kitti(box)
    corners = kitti_corners(kitti)
    full = project_box_2d(corners, calib.P2)
    clipped = project_box_2d(corners, calib.P2, (width, height))
    if full is None or clipped is None:  # behind the camera
        return None
    x1, y1, x2, y2 = full
    if x2 < 0 or y2 < 0 or x1 > width - 1 or y1 > height - 1:  # misses the image
        return None
    full_area = _area(full)
    truncated = 1.0 - _area(clipped) / full_area if full_area > 0 else 0.0
    return KittiLabel(
        type=type, truncated=min(max(truncated, 0.0), 1.0), occluded=occluded,
        alpha=kitti.alpha, bbox=clipped, h=kitti.h, w=kitti.w, l=kitti.l,
        x=kitti.x, y=kitti.y, z=kitti.z, ry=kitti.ry, score=score,
    )  # fmt: skip
