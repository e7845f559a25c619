"""How dense and how noisy a map's surfaces are, so that discovery's rules can scale with them.

The clustering's size rule (``min_cluster_points``, the paper's 2,000 points) and its shape rules
(the circle fits' inlier distance of 2 cm) were tuned on 1280 x 720 recordings fused every fifth
frame. A map fused from other frames -- a voxel-mean map of point files, whose density grows with
the resolution and the frame count, a provided SLAM or TLS map, a TSDF of noisier (lower
resolution) frames, whose surfaces are thicker -- holds the same trees with other numbers.
:func:`measure_density` measures, on a seeded sample of the map's points, the two numbers those rules
depend on:

* ``surface_density_per_m2``: the median, over the sample, of the points within ``radius_m``
  (the point itself left out) over ``pi radius_m^2``: points per square metre of surface (a TSDF
  map of 15 mm voxels, two surface lines per voxel: some 20,000 at any resolution);
* ``surface_noise_m``: the median, over the sample, of the RMS distance of those neighbours to
  their best-fitting plane (the smallest principal axis): the thickness of the fused surface.

:func:`scaled_rules` turns them into the clustering's rules: point counts scale with
``surface_density_per_m2 / reference_density_per_m2`` and the inlier distances with
``surface_noise_m / reference_noise_m`` (never below the reference's values).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

__all__ = ["MapDensity", "measure_density", "scaled_count", "scaled_distance"]

#: Points per m^2 of the maps the rules were tuned on (TSDF, 15 mm voxels, 2 lines per voxel).
REFERENCE_DENSITY_PER_M2 = 20_000.0
#: Surface thickness (RMS, m) of those maps: the 2 cm inlier distance is 2.5 times it.
REFERENCE_NOISE_M = 0.008


@dataclass(frozen=True)
class MapDensity:
    """Surface density (points per m^2) and surface noise (RMS thickness, m) of a map."""

    surface_density_per_m2: float
    surface_noise_m: float
    samples: int


def measure_density(
    points: npt.ArrayLike, *, radius_m: float = 0.05, samples: int = 2000, seed: int = 0
) -> MapDensity:
    """Measure a map's surface density and noise (module docstring).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        Finite map points, metres (for the clustering: the non-ground points).
    radius_m : float, default=0.05
        Neighbourhood radius, metres.
    samples : int, default=2000
        Points sampled (all of them when there are fewer), seeded by ``seed``.
    seed : int, default=0
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    if not (math.isfinite(radius_m) and radius_m > 0) or samples < 1:
        raise ValueError(f"need radius_m > 0 and samples >= 1, got {radius_m}, {samples}")
    if len(pts) < 4:
        raise ValueError(f"need at least 4 points to measure a density, got {len(pts)}")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(pts), min(samples, len(pts)), replace=False)
    tree = cKDTree(pts)
    counts, noise = [], []
    for neighbours in tree.query_ball_point(pts[pick], radius_m):
        counts.append(len(neighbours) - 1)
        if len(neighbours) >= 4:
            local = pts[neighbours] - pts[neighbours].mean(axis=0)
            smallest = float(np.linalg.eigvalsh(local.T @ local / len(local))[0])
            noise.append(math.sqrt(max(smallest, 0.0)))
    density = float(np.median(counts)) / (math.pi * radius_m**2)
    return MapDensity(density, float(np.median(noise)) if noise else 0.0, len(pick))


def scaled_count(count: int, density: MapDensity, reference_per_m2: float) -> int:
    """``count`` points of a map of ``reference_per_m2`` points per m^2, on this map (>= 1)."""
    return max(1, round(count * density.surface_density_per_m2 / reference_per_m2))


def scaled_distance(distance_m: float, density: MapDensity, reference_noise_m: float) -> float:
    """An inlier distance set for surfaces ``reference_noise_m`` thick, on this map's surfaces
    (never below ``distance_m``)."""
    return max(distance_m, distance_m * density.surface_noise_m / reference_noise_m)
