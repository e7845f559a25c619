"""Procedural surface textures of the stereo renderer: functions of the 3-D surface point.

Texture is value noise (smooth, C1, interpolation of hashed integer-lattice values; vectorised
32-bit integer hashing) summed over octaves. Octaves whose cells are smaller than about two
pixels are faded out, as a camera integrates over a pixel: the caller passes the pixel footprint
(metres per pixel), so there is no aliasing that would differ between two views, and distant
surfaces carry less texture. Because every value depends only on the surface point (and the
footprint, which is the same in both views of a rectified pair), the left and right images
show the same pattern.

The materials return linear albedo (RGB in about [0, 1]) from a base colour:

- :func:`bark_albedo`: furrows about six times longer along the cone axis than around it,
  fine detail and large patches;
- :func:`foliage_albedo`: leaf blotches with dark gaps and a yellow-green hue variation;
- :func:`litter_albedo`: ground leaf litter at three scales (humus patches, leaves, detail);
- :func:`sky_rgb`: a smooth gradient of the ray elevation, hazy below the horizon, no texture.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["bark_albedo", "fbm", "foliage_albedo", "litter_albedo", "sky_rgb", "value_noise"]

_PRIMES = (np.uint32(0x8DA6B343), np.uint32(0xD8163841), np.uint32(0xCB1AB31F))
_SKY_HORIZON = np.array([205.0, 215.0, 225.0], dtype=np.float32)
_SKY_ZENITH = np.array([105.0, 150.0, 215.0], dtype=np.float32)
_HAZE = np.array([120.0, 118.0, 105.0], dtype=np.float32)
_LEAF_TINT = np.array([0.95, 1.15, 0.55], dtype=np.float32)
_HUMUS_TINT = np.array([0.55, 0.55, 0.6], dtype=np.float32)
_BARK_CELL_M = np.array([0.06, 0.06, 0.36], dtype=np.float32)

FloatArray = npt.NDArray[np.float32]
Floats = npt.NDArray[np.floating[Any]]


def _mix(h: npt.NDArray[np.uint32]) -> npt.NDArray[np.uint32]:
    """Avalanche 32-bit hashes (wrapping integer arithmetic)."""
    h = h ^ (h >> np.uint32(16))
    h *= np.uint32(0x7FEB352D)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x846CA68B)
    h ^= h >> np.uint32(16)
    return h


def value_noise(coords: npt.ArrayLike, seed: int) -> FloatArray:
    """2-D or 3-D value noise: hashed lattice values in [0, 1), smoothly (C1) interpolated.

    Parameters
    ----------
    coords : array-like of shape (N, 2) or (N, 3)
        Points in lattice units (one cell per unit).
    seed : int
        Lattice seed.

    Returns
    -------
    ndarray of shape (N,), float32
        In [0, 1); equal points give equal values.
    """
    c = np.asarray(coords, dtype=np.float32)
    if c.ndim != 2 or c.shape[1] not in (2, 3):
        raise ValueError(f"coords must have shape (N, 2) or (N, 3), got {c.shape}")
    dim = c.shape[1]
    floor = np.floor(c)
    frac = c - floor
    smooth = frac * frac * (np.float32(3.0) - np.float32(2.0) * frac)
    cell = floor.astype(np.int32).view(np.uint32)
    salt = np.uint32((seed * 0x9E3779B9 + 0x632BE5AB) & 0xFFFFFFFF)
    # Per-axis hash terms and interpolation weights of the lower (0) and upper (1) corner.
    parts = [[(cell[:, a] + np.uint32(k)) * _PRIMES[a] for k in (0, 1)] for a in range(dim)]
    weights = [[np.float32(1.0) - smooth[:, a], smooth[:, a]] for a in range(dim)]
    out = np.zeros(len(c), dtype=np.float32)
    for corner in itertools.product((0, 1), repeat=dim):
        h = salt ^ parts[0][corner[0]]
        weight = weights[0][corner[0]]
        for axis in range(1, dim):
            h = h ^ parts[axis][corner[axis]]
            weight = weight * weights[axis][corner[axis]]
        out += weight * (_mix(h) >> np.uint32(8)).astype(np.float32)
    out *= np.float32(2.0**-24)
    return out


def fbm(
    coords: npt.ArrayLike,
    footprint_cells: npt.ArrayLike,
    octaves: int,
    gain: float,
    seed: int,
    *,
    ridged: bool = False,
) -> FloatArray:
    """Zero-mean sum of value-noise octaves, those finer than about two pixels faded out.

    Parameters
    ----------
    coords : array-like of shape (N, 2) or (N, 3)
        Points in units of the coarsest cell.
    footprint_cells : array-like of shape (N,)
        Pixel footprint in the same units; octave ``o`` (cell ``2**-o``) has full weight at two
        or more pixels per cell and none at one or fewer.
    octaves : int
        Number of octaves, each half the cell of the previous one.
    gain : float
        Amplitude ratio of successive octaves.
    seed : int
        Lattice seed.
    ridged : bool, default=False
        Fold each octave (``|2 n - 1|``): sharp dark creases, like bark furrows.

    Returns
    -------
    ndarray of shape (N,), float32
        Full detail spans about [-0.5, 0.5]; faded octaves contribute nothing.
    """
    c = np.asarray(coords, dtype=np.float32)
    footprint = np.asarray(footprint_cells, dtype=np.float32)
    total = np.zeros(len(c), dtype=np.float32)
    norm = sum(gain**o for o in range(octaves))
    for o in range(octaves):
        scale = np.float32(2.0**o)
        weight = np.clip(np.float32(1.0) / (footprint * scale) - np.float32(1.0), 0, 1)
        sel = np.flatnonzero(weight > 0)
        if sel.size == 0:
            break  # finer octaves are faded out too
        noise = value_noise(c[sel] * scale, seed * 131 + o)
        if ridged:
            noise = np.abs(np.float32(2.0) * noise - np.float32(1.0))
        total[sel] += np.float32(gain**o / norm) * weight[sel] * (noise - np.float32(0.5))
    return total


def _noise(
    points: Floats, footprint: Floats, cell_m: float, octaves: int, gain: float, seed: int
) -> FloatArray:
    """``fbm`` of metric points with a coarsest cell of ``cell_m`` metres."""
    cell = np.float32(cell_m)
    return fbm(points / cell, footprint / cell, octaves, gain, seed)


def bark_albedo(local: Floats, footprint: Floats, base: Floats, seed: int) -> FloatArray:
    """Bark at cone-local points ``(e1, e2, along-axis)`` (N, 3), metres; ``base`` (N, 3)."""
    furrows = fbm(local / _BARK_CELL_M, footprint / _BARK_CELL_M[0], 5, 0.8, seed + 1, ridged=True)
    fine = _noise(local, footprint, 0.015, 3, 0.7, seed + 2)
    patches = _noise(local, footprint, 0.3, 2, 0.5, seed + 3)
    shade = 1.0 + 2.4 * furrows + 1.6 * fine + 0.8 * patches
    return base * np.clip(shade, 0.15, 2.2)[:, None]


def foliage_albedo(points: Floats, footprint: Floats, base: Floats, seed: int) -> FloatArray:
    """Foliage and bushes at world points (N, 3), metres: blotches, hue between clusters."""
    blotches = _noise(points, footprint, 0.12, 6, 0.8, seed + 4)
    hue = np.clip(0.5 + 2.0 * _noise(points, footprint, 0.6, 2, 0.5, seed + 5), 0, 1)
    tint = 1.0 + hue[:, None] * (_LEAF_TINT - 1.0)
    return base * tint * np.clip(1.0 + 3.2 * blotches, 0.2, 2.0)[:, None]


def litter_albedo(points: Floats, footprint: Floats, base: Floats, seed: int) -> FloatArray:
    """Ground at world points (N, 3; x, y used): humus (~0.5 m), leaves (~6 cm), detail (~1 cm)."""
    points = points[:, :2]
    patches = np.clip(0.5 + 2.0 * _noise(points, footprint, 0.5, 2, 0.5, seed + 6), 0, 1)
    leaves = _noise(points, footprint, 0.06, 3, 0.7, seed + 7)
    detail = _noise(points, footprint, 0.012, 3, 0.7, seed + 8)
    tint = 1.0 + patches[:, None] * (_HUMUS_TINT - 1.0)
    return base * tint * np.clip(1.1 + 2.4 * leaves + 1.2 * detail, 0.15, 2.2)[:, None]


def sky_rgb(dirs: Floats) -> FloatArray:
    """Sky colour (N, 3), grey levels, of world ray directions (N, 3): a smooth gradient."""
    elevation = dirs[:, 2] / np.linalg.norm(dirs, axis=1)
    up = np.sqrt(np.clip(elevation, 0, 1))[:, None]
    down = np.clip(-4.0 * elevation, 0, 1)[:, None]
    sky = _SKY_HORIZON + up * (_SKY_ZENITH - _SKY_HORIZON) + down * (_HAZE - _SKY_HORIZON)
    return sky.astype(np.float32)
