"""Compiled (numba) kernels of the fast path (:mod:`pipeline.sparsify.rays`).

One pass over the pixels of a frame does what the fast path needs from every pixel: its squared
range ``(x*x + y*y) + z*z`` in float32 (elementwise, in that order, no fused multiply-add: the
same value as :func:`pipeline.sparsify.cells._squared_range`), the validity test (``0 < s <=
limit``, which NaN fails) and the running nearest pixel of its cell. Pixels are visited in
ascending order and a cell only changes hands for a strictly smaller range, so equal ranges go to
the lower pixel index, as in the general path.

Compiled on first use and cached on disk (``cache=True``): only a machine's first call pays it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: ``cell`` table values of pixels outside the scan, and of pixels binned from their point.
OUT = -1
BAND = -2


@njit(cache=True, nogil=True)
def nearest_per_cell(
    flat: np.ndarray,
    cell: np.ndarray,
    limit: np.float32,
    best_range: np.ndarray,
    best_pixel: np.ndarray,
    band_pixel: np.ndarray,
    band_range: np.ndarray,
) -> int:
    """The nearest valid pixel of every cell, and the valid band pixels.

    Parameters
    ----------
    flat : ndarray of shape (P, 3), float32
        The frame's points (m), pixel by pixel.
    cell : ndarray of shape (P,), int32
        Cell of each pixel's ray, :data:`OUT` or :data:`BAND`.
    limit : float32
        Largest squared range (m^2) kept.
    best_range, best_pixel : ndarray of shape (C,), float32 and int64
        Filled with +inf and -1 by the caller; on return the least squared range of each cell
        and its first pixel (-1 where the cell has no valid pixel of known cell).
    band_pixel, band_range : ndarray of shape (>= band pixels,), int64 and float32
        On return, the first ``n`` entries hold the valid band pixels (ascending) and their
        squared ranges.

    Returns
    -------
    int
        ``n``, the number of valid band pixels.
    """
    n_band = 0
    zero = np.float32(0.0)
    for p in range(cell.shape[0]):
        c = cell[p]
        if c == OUT:
            continue
        x = flat[p, 0]
        y = flat[p, 1]
        z = flat[p, 2]
        s = x * x + y * y
        s = s + z * z
        if not (s > zero and s <= limit):  # NaN, inf, the origin, beyond the range limit
            continue
        if c >= 0:
            if s < best_range[c]:
                best_range[c] = s
                best_pixel[c] = p
        else:
            band_pixel[n_band] = p
            band_range[n_band] = s
            n_band += 1
    return n_band


@njit(cache=True, nogil=True)
def merge_band(
    pixel: np.ndarray,
    squared_range: np.ndarray,
    cell: np.ndarray,
    best_range: np.ndarray,
    best_pixel: np.ndarray,
) -> None:
    """Fold band pixels (their cells from their points) into the cells' nearest pixels.

    ``pixel``, ``squared_range`` and ``cell`` (shape (B,)) describe the band pixels in the scan;
    a band pixel takes a cell from its holder for a smaller range, or an equal one at a lower
    pixel index.
    """
    for i in range(pixel.shape[0]):
        c = cell[i]
        s = squared_range[i]
        if s < best_range[c] or (s == best_range[c] and pixel[i] < best_pixel[c]):
            best_range[c] = s
            best_pixel[c] = pixel[i]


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
