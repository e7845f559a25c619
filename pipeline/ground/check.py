"""Is a RANSAC plane the ground? Two tests a canopy or a slope fails.

RANSAC takes the plane with the most points within its slab. On a map with ground that is the
ground; on a terrestrial-laser plot cleaned of its ground points it can be the canopy (the densest
horizontal layer), and on a steep slope it is a band across the hill. Either way the plane is not
under the map. :func:`check_plane` accepts a plane only when

* most points are above it: at least ``min_above_fraction`` of the points lie above the plane's
  lower slab face (signed height ``>= -distance_m``); a canopy plane has the trunks below it;
* it lies near the lowest points: in at least ``min_near_fraction`` of the ``cell_m`` grid cells
  holding ``min_points_per_cell`` points, the cell's ``low_percentile`` height above the plane is
  within ``distance_m`` of it; on a slope the uphill and downhill cells are far off.

A plane that fails says why in one sentence (:attr:`PlaneCheck.reason`), for the run's summary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from pipeline.ground.ransac import GroundPlane

__all__ = ["PlaneCheck", "PlaneCheckConfig", "check_plane"]


@dataclass(frozen=True)
class PlaneCheckConfig:
    """Thresholds of :func:`check_plane`.

    Parameters
    ----------
    min_above_fraction : float, default=0.9
        Least fraction of the points at or above the slab's lower face, in (0, 1].
    min_near_fraction : float, default=0.6
        Least fraction of the occupied cells whose low points lie within the slab, in (0, 1].
    cell_m : float, default=2.0
        Cell edge of the lowest-points test, metres, > 0.
    low_percentile : float, default=5.0
        A cell's low height is this percentile of its points' heights above the plane, in
        [0, 50].
    min_points_per_cell : int, default=20
        Cells with fewer points are left out of the lowest-points test, >= 1.
    """

    min_above_fraction: float = 0.9
    min_near_fraction: float = 0.6
    cell_m: float = 2.0
    low_percentile: float = 5.0
    min_points_per_cell: int = 20

    def __post_init__(self) -> None:
        for name in ("min_above_fraction", "min_near_fraction"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value <= 1):
                raise ValueError(f"{name} must be in (0, 1], got {value!r}")
        if not (isinstance(self.cell_m, int | float) and math.isfinite(self.cell_m)):
            raise ValueError(f"cell_m must be a finite number, got {self.cell_m!r}")
        if self.cell_m <= 0:
            raise ValueError(f"cell_m must be > 0, got {self.cell_m!r}")
        if not 0 <= self.low_percentile <= 50:
            raise ValueError(f"low_percentile must be in [0, 50], got {self.low_percentile!r}")
        if isinstance(self.min_points_per_cell, bool) or not isinstance(
            self.min_points_per_cell, int
        ):
            raise ValueError(
                f"min_points_per_cell must be an int, got {self.min_points_per_cell!r}"
            )
        if self.min_points_per_cell < 1:
            raise ValueError(f"min_points_per_cell must be >= 1, got {self.min_points_per_cell}")


@dataclass(frozen=True)
class PlaneCheck:
    """What :func:`check_plane` measured.

    Attributes
    ----------
    above_fraction : float
        Fraction of the points at or above the slab's lower face.
    near_fraction : float
        Fraction of the occupied cells whose low points lie within the slab (1.0 without any
        occupied cell).
    cells : int
        Occupied cells of the lowest-points test.
    reason : str or None
        Why the plane is not the ground; None when it passed both tests.
    """

    above_fraction: float
    near_fraction: float
    cells: int
    reason: str | None

    @property
    def ok(self) -> bool:
        return self.reason is None


def check_plane(
    points: npt.ArrayLike,
    plane: GroundPlane,
    distance_m: float,
    config: PlaneCheckConfig | None = None,
) -> PlaneCheck:
    """Test whether ``plane`` lies under ``points`` (module docstring).

    Parameters
    ----------
    points : array-like of shape (N, 3)
        The map the plane was fitted to (finite, metres, z up), N >= 1.
    plane : GroundPlane
        The fitted plane (unit normal pointing up).
    distance_m : float
        The plane's slab half-thickness (RANSAC's ``distance_m``), metres, > 0.
    config : PlaneCheckConfig, optional
    """
    cfg = config or PlaneCheckConfig()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points must have shape (N, 3) with N >= 1, got {pts.shape}")
    if not (math.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"distance_m must be > 0, got {distance_m!r}")
    height = plane.signed_height(pts)
    above = float(np.count_nonzero(height >= -distance_m)) / len(pts)
    ij = np.floor((pts[:, :2] - pts[:, :2].min(axis=0)) / cfg.cell_m).astype(np.int64)
    flat = ij[:, 0] * (int(ij[:, 1].max()) + 1) + ij[:, 1]
    order = np.lexsort((height, flat))
    _, start, counts = np.unique(flat[order], return_index=True, return_counts=True)
    occupied = counts >= cfg.min_points_per_cell
    pick = start + np.floor((counts - 1) * cfg.low_percentile / 100.0).astype(np.int64)
    low = height[order][pick[occupied]]
    n_cells = int(np.count_nonzero(occupied))
    near = float(np.count_nonzero(np.abs(low) <= distance_m)) / n_cells if n_cells else 1.0
    reason = None
    if above < cfg.min_above_fraction:
        reason = (
            f"only {above:.0%} of the map's points lie above the RANSAC plane (need "
            f"{cfg.min_above_fraction:.0%}): it is not under the map (a canopy, or a plot without "
            "ground points?)"
        )
    elif near < cfg.min_near_fraction:
        reason = (
            f"the RANSAC plane lies within {distance_m:g} m of the lowest points in only "
            f"{near:.0%} of the {n_cells} {cfg.cell_m:g} m cells (need "
            f"{cfg.min_near_fraction:.0%}): the ground is not a plane (a slope?)"
        )
    return PlaneCheck(above_fraction=above, near_fraction=near, cells=n_cells, reason=reason)
