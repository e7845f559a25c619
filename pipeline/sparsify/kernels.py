"""Compiled (numba) kernels of the fast path (:mod:`pipeline.sparsify.rays`).

One pass over the pixels of a frame does what the fast path needs from every pixel: its squared
range ``(x*x + y*y) + z*z`` in float32 (elementwise, in that order, no fused multiply-add: the
same value as :func:`pipeline.sparsify.cells._squared_range`), the validity test (``0 < s <=
limit``, which NaN fails) and the nearest pixel of its cell.

The nearest pixel is kept as one integer key per cell, ``(bits(s) - 1) << 32 | pixel`` (uint64),
and a cell keeps the least key: for positive float32 values the bit patterns (uint32) sort as the
values do, so the least key is the least squared range and, among equal ranges, the lowest pixel
index, as in the general path. Subtracting 1 sends the origin (``s = +0``, bit pattern 0) to the
top of the range; NaN, +inf and every range beyond the limit have patterns above the limit's:
``0 < s <= limit`` is ``bits(s) - 1 < bits(limit)`` in uint32 arithmetic, and a key whose high
half fails that is no point at all. Keys make the per-pixel update a branch-free integer minimum
(the range comparison used to be a data-dependent branch, mispredicted about as often as taken).
The squared ranges of all pixels are computed first, into a float32 buffer (a loop the compiler
vectorises), then folded into the keys: two plain passes measured faster than one fused loop or
chunks of a few thousand pixels.

Compiled on first use and cached on disk (``cache=True``): only a machine's first call pays it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: ``cell`` table values of pixels outside the scan, and of pixels binned from their point.
OUT = -1
BAND = -2
#: A cell's key before any pixel: above every key.
NO_KEY = np.uint64(0xFFFF_FFFF_FFFF_FFFF)

_LOW_32 = np.uint64(0xFFFF_FFFF)
_SHIFT = np.uint64(32)


def range_bits_limit(limit: np.float32) -> np.uint32:
    """The uint32 bit pattern of a non-negative float32 squared-range limit (m^2)."""
    return np.array([limit], dtype=np.float32).view(np.uint32)[0]


@njit(cache=True, nogil=True)
def _squared_ranges(coords: np.ndarray, out: np.ndarray) -> None:
    """``out[p] = (x*x + y*y) + z*z`` of pixel ``p`` (float32; a loop the compiler vectorises)."""
    for p in range(out.shape[0]):
        x = coords[3 * p]
        y = coords[3 * p + 1]
        z = coords[3 * p + 2]
        s = x * x + y * y
        out[p] = s + z * z


@njit(cache=True, nogil=True)
def nearest_keys(
    coords: np.ndarray,
    cell: np.ndarray,
    limit_bits: np.uint32,
    best_key: np.ndarray,
    band_pixel: np.ndarray,
    band_key: np.ndarray,
) -> int:
    """The least key of every cell, and the valid band pixels with their keys.

    Parameters
    ----------
    coords : ndarray of shape (3 * P,), float32
        The frame's points (m), pixel by pixel, ``x, y, z`` each (a flat view: indexing it is a
        third faster than indexing a (P, 3) array); ``P < 2 ** 32``.
    cell : ndarray of shape (P,), int32
        Cell of each pixel's ray, :data:`OUT` or :data:`BAND`.
    limit_bits : uint32
        Bit pattern of the largest squared range (m^2, float32) kept.
    best_key : ndarray of shape (C,), uint64
        Filled with :data:`NO_KEY` by the caller; on return the least key of each cell's pixels
        of known cell (valid or not: see :func:`kept_pixels`).
    band_pixel, band_key : ndarray of shape (>= band pixels,), int64 and uint64
        On return, the first ``n`` entries hold the valid band pixels (ascending) and their keys.

    Returns
    -------
    int
        ``n``, the number of valid band pixels.
    """
    squared = np.empty(cell.shape[0], dtype=np.float32)
    _squared_ranges(coords, squared)
    bits = squared.view(np.uint32)
    one = np.uint32(1)
    n_band = 0
    for p in range(cell.shape[0]):
        c = cell[p]
        b = bits[p] - one
        if c >= 0:
            best_key[c] = min(best_key[c], (np.uint64(b) << _SHIFT) | np.uint64(p))
        elif c == BAND and b < limit_bits:
            band_pixel[n_band] = p
            band_key[n_band] = (np.uint64(b) << _SHIFT) | np.uint64(p)
            n_band += 1
    return n_band


@njit(cache=True, nogil=True)
def merge_band(band_key: np.ndarray, cell: np.ndarray, best_key: np.ndarray) -> None:
    """Fold band pixels (their cells from their points) into the cells' least keys.

    ``band_key`` and ``cell`` (shape (B,)) describe the band pixels in the scan.
    """
    for i in range(band_key.shape[0]):
        c = cell[i]
        best_key[c] = min(best_key[c], band_key[i])


@njit(cache=True, nogil=True)
def kept_pixels(best_key: np.ndarray, limit_bits: np.uint32) -> np.ndarray:
    """The pixel of every cell whose least key is a valid point, by cell (int64, shape (M,))."""
    out = np.empty(best_key.shape[0], dtype=np.int64)
    n = 0
    for c in range(best_key.shape[0]):
        key = best_key[c]
        if np.uint32(key >> _SHIFT) < limit_bits:
            out[n] = np.int64(key & _LOW_32)
            n += 1
    return out[:n]


@njit(cache=True, nogil=True)
def gather_points(flat: np.ndarray, kept: np.ndarray, out: np.ndarray) -> None:
    """``out[i] = [x, y, z, 0]`` of row ``kept[i]`` of ``flat`` (P, 3), cast to float32.

    ``out`` has shape (M, 4), float32. ``np.take(..., axis=0)`` copies a row at a time through a
    generic path; this is four times faster for a 720p frame's ~44,000 rows.
    """
    zero = np.float32(0.0)
    for i in range(kept.shape[0]):
        k = kept[i]
        out[i, 0] = flat[k, 0]
        out[i, 1] = flat[k, 1]
        out[i, 2] = flat[k, 2]
        out[i, 3] = zero


@njit(cache=True, nogil=True)
def grey_from_uint8(rgb: np.ndarray, kept: np.ndarray, out: np.ndarray) -> None:
    """``out[i, 3] = ((r + g + b) / 3.0 / 255.0)`` (float64, then float32) of row ``kept[i]``.

    ``rgb`` has shape (P, 3), uint8: the integer sum is exact, so this is the float64 mean of the
    three values divided by 255, the same value numpy's ``mean(axis=1) / 255`` gives.
    """
    for i in range(kept.shape[0]):
        k = kept[i]
        total = np.int64(rgb[k, 0]) + np.int64(rgb[k, 1]) + np.int64(rgb[k, 2])
        out[i, 3] = np.float32(np.float64(total) / 3.0 / 255.0)
