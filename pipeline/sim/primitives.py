"""Geometric primitives of a simulated scene, stored as arrays for vectorized ray casting.

Two kinds cover every object: truncated cones (trunks, branches, logs; a cylinder is a cone
with equal radii) and axis-aligned ellipsoids (foliage, crowns, bushes). All coordinates are
in the world frame (z up), metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt


class SurfaceClass(IntEnum):
    """Per-pixel surface class written as the ``semantic`` array."""

    SKY = 0
    GROUND = 1
    TRUNK = 2
    BRANCH = 3
    FOLIAGE = 4
    BUSH = 5
    LOG = 6


def _frozen(arr: npt.ArrayLike, dtype: type, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    out: np.ndarray = np.array(arr, dtype=dtype, copy=True)
    if out.ndim != 1 + len(shape_tail) or out.shape[1:] != shape_tail:
        raise ValueError(
            f"{name} must have shape (n, {', '.join(map(str, shape_tail))}), got {out.shape}"
        )
    if out.dtype.kind == "f" and not np.all(np.isfinite(out)):
        raise ValueError(f"{name} must be finite")
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ConeSet:
    """``n`` truncated cones, each from ``start`` along unit ``axis`` for ``length_m``.

    The radius varies linearly from ``radius_start_m`` at the start to ``radius_end_m`` at the
    end. The end caps are open (not intersected).

    Parameters
    ----------
    start : ndarray of shape (n, 3)
        Start points, metres.
    axis : ndarray of shape (n, 3)
        Axis directions (normalised here).
    length_m, radius_start_m, radius_end_m : ndarray of shape (n,)
        Length and radii, metres, > 0.
    instance : ndarray of shape (n,), int32
        Tree id, -1 for none.
    semantic : ndarray of shape (n,), uint8
        ``SurfaceClass`` values.
    color : ndarray of shape (n, 3), uint8
        Base RGB colour.
    """

    start: npt.NDArray[np.float64]
    axis: npt.NDArray[np.float64]
    length_m: npt.NDArray[np.float64]
    radius_start_m: npt.NDArray[np.float64]
    radius_end_m: npt.NDArray[np.float64]
    instance: npt.NDArray[np.int32]
    semantic: npt.NDArray[np.uint8]
    color: npt.NDArray[np.uint8]

    def __post_init__(self) -> None:
        axis = np.asarray(self.axis, dtype=np.float64)
        norms = np.linalg.norm(axis, axis=-1, keepdims=True) if axis.size else axis
        if axis.size and np.any(norms < 1e-12):
            raise ValueError("cone axes must be non-zero")
        set_ = object.__setattr__
        set_(self, "start", _frozen(self.start, np.float64, (3,), "start"))
        set_(self, "axis", _frozen(axis / norms if axis.size else axis, np.float64, (3,), "axis"))
        for name in ("length_m", "radius_start_m", "radius_end_m"):
            arr = _frozen(getattr(self, name), np.float64, (), name)
            if np.any(arr <= 0):
                raise ValueError(f"{name} must be > 0")
            set_(self, name, arr)
        set_(self, "instance", _frozen(self.instance, np.int32, (), "instance"))
        set_(self, "semantic", _frozen(self.semantic, np.uint8, (), "semantic"))
        set_(self, "color", _frozen(self.color, np.uint8, (3,), "color"))
        n = len(self.start)
        if any(len(getattr(self, f)) != n for f in self.__dataclass_fields__):
            raise ValueError("all ConeSet arrays must have the same length")

    def __len__(self) -> int:
        return len(self.start)

    @property
    def end(self) -> npt.NDArray[np.float64]:
        """End points (n, 3), metres."""
        return self.start + self.axis * self.length_m[:, None]


@dataclass(frozen=True, eq=False)
class EllipsoidSet:
    """``n`` axis-aligned ellipsoids.

    Parameters
    ----------
    center : ndarray of shape (n, 3)
        Centres, metres.
    radii_m : ndarray of shape (n, 3)
        Semi-axes along world x, y, z, metres, > 0.
    instance, semantic, color
        As in ``ConeSet``.
    """

    center: npt.NDArray[np.float64]
    radii_m: npt.NDArray[np.float64]
    instance: npt.NDArray[np.int32]
    semantic: npt.NDArray[np.uint8]
    color: npt.NDArray[np.uint8]

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "center", _frozen(self.center, np.float64, (3,), "center"))
        radii = _frozen(self.radii_m, np.float64, (3,), "radii_m")
        if np.any(radii <= 0):
            raise ValueError("radii_m must be > 0")
        set_(self, "radii_m", radii)
        set_(self, "instance", _frozen(self.instance, np.int32, (), "instance"))
        set_(self, "semantic", _frozen(self.semantic, np.uint8, (), "semantic"))
        set_(self, "color", _frozen(self.color, np.uint8, (3,), "color"))
        n = len(self.center)
        if any(len(getattr(self, f)) != n for f in self.__dataclass_fields__):
            raise ValueError("all EllipsoidSet arrays must have the same length")

    def __len__(self) -> int:
        return len(self.center)
