"""A simulated forest plot as one georeferenced LAZ file (a map-only recording), written with laspy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

TREES = ((2.0, 3.0, 0.30), (7.0, 4.0, 0.24), (4.0, 9.0, 0.36), (10.0, 10.0, 0.20))
"""x (m), y (m), diameter (m) of the plot's trunks, plot frame."""
ORIGIN = (500_000.0, 5_000_000.0, 300.0)
"""Where the plot lies in its projected CRS (UTM-like), metres."""


def plot_cloud(*, ground: bool = True, canopy: bool = False, seed: int = 0) -> np.ndarray:
    """(N, 3) float64 plot-frame points: 6 m trunk surfaces (5000 points each, 3 mm noise), a
    ground plane at z 0 (2 cm noise) and/or a dense canopy layer at z 8-9 m over 14 x 14 m."""
    rng = np.random.default_rng(seed)
    parts = []
    for x, y, d in TREES:
        n = 5000
        angle = rng.uniform(0, 2 * np.pi, n)
        radius = d / 2 + rng.normal(0, 0.003, n)
        parts.append(
            np.c_[x + radius * np.cos(angle), y + radius * np.sin(angle), rng.uniform(0, 6, n)]
        )
    if ground:
        parts.append(np.c_[rng.uniform(-1, 13, (30_000, 2)), rng.normal(0, 0.02, 30_000)])
    if canopy:
        parts.append(np.c_[rng.uniform(-1, 13, (40_000, 2)), rng.uniform(8, 9, 40_000)])
    return np.concatenate(parts)


def write_laz(path: Path, points: np.ndarray, origin: tuple[float, float, float] = ORIGIN) -> Path:
    """``points + origin`` as a LAZ file (point format 3, millimetre scale)."""
    import laspy

    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.asarray(origin)
    las = laspy.LasData(header)
    world = points + np.asarray(origin)
    las.x, las.y, las.z = world[:, 0], world[:, 1], world[:, 2]
    las.write(str(path))
    return path
