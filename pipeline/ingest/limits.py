"""Size and value limits of an ingest, checked from file headers before any array is read.

A recording is refused, with a message naming the file, when a frame holds more points than
``max_points_per_frame``, when its arrays together need more than ``max_recording_bytes`` once
stored, or when a coordinate is infinite or farther than ``max_abs_coordinate_m`` from the camera
(NaN stays allowed: it marks pixels without depth). The header checks cost a few hundred bytes per
file, so a ``.npz`` whose header claims 10^12 points is refused without allocating anything.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt

DEFAULT_MAX_POINTS_PER_FRAME = 20_000_000
DEFAULT_MAX_RECORDING_BYTES = 64 * 1024**3
DEFAULT_MAX_ABS_COORDINATE_M = 1.0e6


@dataclass(frozen=True)
class IngestLimits:
    """Limits an ingest enforces.

    Parameters
    ----------
    max_points_per_frame : int, default=20_000_000
        Most points (pixels of an organized cloud) one frame may hold; > 0.
    max_recording_bytes : int, default=64 GiB
        Most bytes the stored arrays of one recording may take (points and colours of every
        frame, uncompressed); > 0.
    max_abs_coordinate_m : float, default=1e6
        Largest accepted absolute value of a point coordinate or a pose translation, metres; > 0.
    """

    max_points_per_frame: int = DEFAULT_MAX_POINTS_PER_FRAME
    max_recording_bytes: int = DEFAULT_MAX_RECORDING_BYTES
    max_abs_coordinate_m: float = DEFAULT_MAX_ABS_COORDINATE_M

    def __post_init__(self) -> None:
        for name in ("max_points_per_frame", "max_recording_bytes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        value = self.max_abs_coordinate_m
        if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
            raise ValueError(f"max_abs_coordinate_m must be a finite number > 0, got {value!r}")

    def check_point_count(self, path: Path | str, count: int) -> None:
        """``ValueError`` naming ``path`` when ``count`` points exceed the per-frame limit."""
        if count > self.max_points_per_frame:
            raise ValueError(
                f"{path}: {count} points in one frame; at most {self.max_points_per_frame} are "
                "accepted (ARBORIST_MAX_POINTS_PER_FRAME)"
            )

    def check_recording_bytes(self, path: Path | str, total: int) -> None:
        """``ValueError`` naming ``path`` when ``total`` bytes exceed the per-recording limit."""
        if total > self.max_recording_bytes:
            raise ValueError(
                f"{path}: the recording needs {total} bytes of stored arrays; at most "
                f"{self.max_recording_bytes} are accepted (ARBORIST_MAX_RECORDING_BYTES)"
            )

    def check_coordinates(self, path: Path | str, points: npt.NDArray[np.floating]) -> None:
        """``ValueError`` for an infinite or absurdly large coordinate (NaN is allowed)."""
        values = np.asarray(points)
        finite_or_nan = np.isfinite(values) | np.isnan(values)
        if not bool(np.all(finite_or_nan)):
            raise ValueError(f"{path}: points contain an infinite coordinate")
        with np.errstate(invalid="ignore"):
            too_far = np.abs(values) > self.max_abs_coordinate_m
        if bool(np.any(too_far)):
            worst = float(np.nanmax(np.abs(values)))
            raise ValueError(
                f"{path}: a coordinate is {worst:.3g} m from the camera; at most "
                f"{self.max_abs_coordinate_m:.3g} m is accepted"
            )


@dataclass(frozen=True)
class ArrayHeader:
    """Shape and dtype of one stored array, read from its ``.npy`` header."""

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype[np.generic]

    @property
    def nbytes(self) -> int:
        return int(np.prod(self.shape, dtype=object)) * self.dtype.itemsize

    @property
    def leading_count(self) -> int:
        """Elements over all but the last axis (points of a ``(..., 3)`` array)."""
        return int(np.prod(self.shape[:-1], dtype=object)) if self.shape else 1


def _read_npy_header(handle: IO[bytes], name: str) -> ArrayHeader:
    major, _minor = np.lib.format.read_magic(handle)
    if major == 1:
        shape, _fortran, dtype = np.lib.format.read_array_header_1_0(handle)
    else:
        shape, _fortran, dtype = np.lib.format.read_array_header_2_0(handle)
    return ArrayHeader(name, tuple(int(s) for s in shape), dtype)


def npz_headers(path: Path) -> dict[str, ArrayHeader]:
    """The header of every array of a ``.npz`` (or ``.npy``) file; no array data is read.

    Raises
    ------
    ValueError
        Naming the file, when it is missing or not a readable archive.
    """
    path = Path(path)
    try:
        if path.suffix == ".npy":
            with path.open("rb") as handle:
                return {"": _read_npy_header(handle, "")}
        headers: dict[str, ArrayHeader] = {}
        with zipfile.ZipFile(path) as archive:
            for info in archive.infolist():
                if info.filename.endswith(".npy"):
                    with archive.open(info) as member:
                        name = info.filename[:-4]
                        headers[name] = _read_npy_header(member, name)
        return headers
    except FileNotFoundError:
        raise ValueError(f"{path}: missing frame file") from None
    except (OSError, EOFError, zipfile.BadZipFile, ValueError) as exc:
        raise ValueError(f"{path}: unreadable frame file ({type(exc).__name__})") from None


def check_frame_headers(path: Path, limits: IngestLimits) -> int:
    """Check a frame file's ``points`` count from its header; returns the bytes it will store.

    The stored bytes are those of ``points`` and (when present) ``colors``.
    """
    headers = npz_headers(path)
    points = headers.get("points")
    if points is None:
        return 0  # the frame reader reports the missing array
    limits.check_point_count(path, points.leading_count)
    stored = points.nbytes
    if "colors" in headers:
        stored += headers["colors"].nbytes
    return stored
