"""Configuration of a procedural forest plot (see ``pipeline.sim.scene``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class SceneConfig:
    """Parameters of a procedural forest plot.

    Parameters
    ----------
    layout : {"random", "rows"}, default="random"
        ``"random"``: ``n_trees`` stems placed uniformly with minimum spacing (dart throwing).
        ``"rows"``: ``n_rows`` rows of trees parallel to the walking path (the paper's test
        site had two rows along a path), plus ``row_background_trees`` random stems outside.
    plot_size_m : float, default=40.0
        Side of the square plot, metres, in [10, 200].
    n_trees : int, default=40
        Stems for the random layout (fewer if the plot cannot hold them).
    min_spacing_m : float, default=1.5
        Minimum distance between stem centres, metres (and at least the sum of radii + 0.2).
    n_rows : int, default=2
        Rows in the row layout, centred on the path.
    row_spacing_m : float, default=5.0
        Distance between neighbouring rows, metres.
    row_tree_spacing_m : float, default=3.0
        Distance between trees along a row, metres.
    row_jitter_m : float, default=0.3
        Uniform jitter of row tree positions, metres.
    row_background_trees : int, default=0
        Random stems outside the rows (row layout only).
    dbh_median_m, dbh_log_sigma : float, default=0.18, 0.5
        Log-normal diameter at breast height: median (metres) and sigma of ``log(dbh)``.
    dbh_min_m, dbh_max_m : float, default=0.05, 0.8
        Clipping range of the diameter, metres.
    lean_sigma_deg, lean_max_deg : float, default=3.0, 12.0
        Lean from vertical is ``|N(0, sigma)|`` clipped at the maximum, degrees.
    top_radius_fraction : float, default=0.25
        Trunk radius at the top relative to breast height (linear taper), in (0, 1].
    branches_per_tree : float, default=3.0
        Mean (Poisson) number of branches per tree.
    low_foliage_per_tree : float, default=0.7
        Mean (Poisson) number of low foliage blobs next to a trunk.
    crowns : bool, default=True
        Add an ellipsoid crown to every tree.
    n_bushes, n_logs : int, default=12, 4
        Clutter: bushes (ellipsoids) and fallen logs (cylinders lying on the ground).
    slope_deg : float, default=4.0
        Ground slope, degrees, in [0, 30].
    slope_azimuth_deg : float or None, default=None
        Uphill direction (counter-clockwise from +x), degrees; random when None.
    bump_amplitude_m : float, default=0.25
        Bound of the ground bumps around the sloped plane, metres, in [0, 1].
    bump_wavelength_range_m : tuple of float, default=(8.0, 30.0)
        Wavelength range of the bumps, metres.
    n_bump_waves : int, default=4
        Number of sinusoidal bump components.
    path_margin_m : float, default=2.0
        Distance of the path ends from the plot edge, metres.
    path_clearance_m : float, default=1.0
        Free distance between the path and trunk surfaces, bushes and logs, metres.
    """

    layout: Literal["random", "rows"] = "random"
    plot_size_m: float = 40.0
    n_trees: int = 40
    min_spacing_m: float = 1.5
    n_rows: int = 2
    row_spacing_m: float = 5.0
    row_tree_spacing_m: float = 3.0
    row_jitter_m: float = 0.3
    row_background_trees: int = 0
    dbh_median_m: float = 0.18
    dbh_log_sigma: float = 0.5
    dbh_min_m: float = 0.05
    dbh_max_m: float = 0.8
    lean_sigma_deg: float = 3.0
    lean_max_deg: float = 12.0
    top_radius_fraction: float = 0.25
    branches_per_tree: float = 3.0
    low_foliage_per_tree: float = 0.7
    crowns: bool = True
    n_bushes: int = 12
    n_logs: int = 4
    slope_deg: float = 4.0
    slope_azimuth_deg: float | None = None
    bump_amplitude_m: float = 0.25
    bump_wavelength_range_m: tuple[float, float] = (8.0, 30.0)
    n_bump_waves: int = 4
    path_margin_m: float = 2.0
    path_clearance_m: float = 1.0

    def __post_init__(self) -> None:
        if self.layout not in ("random", "rows"):
            raise ValueError(f"layout must be 'random' or 'rows', got {self.layout!r}")
        object.__setattr__(
            self, "bump_wavelength_range_m", tuple(float(v) for v in self.bump_wavelength_range_m)
        )
        floats = {
            name: getattr(self, name)
            for name, f in self.__dataclass_fields__.items()
            if f.type in ("float", "float | None") and getattr(self, name) is not None
        }
        for name, value in floats.items():
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        for name in (
            "n_trees",
            "n_rows",
            "row_background_trees",
            "n_bushes",
            "n_logs",
            "n_bump_waves",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        checks = (
            (10.0 <= self.plot_size_m <= 200.0, "plot_size_m must be in [10, 200]"),
            (self.min_spacing_m > 0, "min_spacing_m must be > 0"),
            (self.n_rows >= 1, "n_rows must be >= 1"),
            (self.row_spacing_m > 0, "row_spacing_m must be > 0"),
            (self.row_tree_spacing_m > 0, "row_tree_spacing_m must be > 0"),
            (self.row_jitter_m >= 0, "row_jitter_m must be >= 0"),
            (
                0 < self.dbh_min_m <= self.dbh_median_m <= self.dbh_max_m,
                "need 0 < dbh_min_m <= dbh_median_m <= dbh_max_m",
            ),
            (self.dbh_max_m <= 3.0, "dbh_max_m must be <= 3"),
            (self.dbh_log_sigma >= 0, "dbh_log_sigma must be >= 0"),
            (
                self.lean_sigma_deg >= 0 and 0 <= self.lean_max_deg < 45,
                "lean_sigma_deg must be >= 0 and lean_max_deg in [0, 45)",
            ),
            (0 < self.top_radius_fraction <= 1, "top_radius_fraction must be in (0, 1]"),
            (
                self.branches_per_tree >= 0 and self.low_foliage_per_tree >= 0,
                "branches_per_tree and low_foliage_per_tree must be >= 0",
            ),
            (0 <= self.slope_deg <= 30, "slope_deg must be in [0, 30]"),
            (0 <= self.bump_amplitude_m <= 1, "bump_amplitude_m must be in [0, 1]"),
            (
                len(self.bump_wavelength_range_m) == 2
                and 0 < self.bump_wavelength_range_m[0] <= self.bump_wavelength_range_m[1],
                "bump_wavelength_range_m must be (min, max) with 0 < min <= max",
            ),
            (
                0 <= self.path_margin_m < self.plot_size_m / 2 - 1,
                "path_margin_m must be >= 0 and leave at least 2 m of path",
            ),
            (self.path_clearance_m >= 0, "path_clearance_m must be >= 0"),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(f"SceneConfig: {message}")
