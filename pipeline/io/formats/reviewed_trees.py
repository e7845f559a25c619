"""The tree map of a review: the accepted trees of a clustering run as CSV and GeoJSON.

What a map-only recording (a TLS or ALS plot) yields once reviewed, and what any sequence's review
yields without a detector: one row per accepted tree. Coordinates are metres in the recording's
own frame: the map's ``origin_m`` (see :mod:`pipeline.io.formats.map_cloud`) is added back, so a
georeferenced cloud gives georeferenced trees. Files are written atomically
(:func:`pipeline.store.atomic.write_atomic`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from pipeline.store.atomic import write_atomic

__all__ = [
    "REVIEWED_TREE_COLUMNS",
    "ReviewedTree",
    "write_reviewed_trees_csv",
    "write_reviewed_trees_geojson",
]

REVIEWED_TREE_COLUMNS = ("id", "x", "y", "diameter_m", "height_m", "base_z_m", "points")


@dataclass(frozen=True)
class ReviewedTree:
    """One accepted tree.

    Parameters
    ----------
    id : int
        The cluster's id.
    x_m, y_m : float
        Trunk centre (the box centre when no trunk was measured), metres, map frame.
    diameter_m : float
        Trunk diameter at breast height, metres; NaN when it was not measured.
    height_m : float
        Height of the tree's points above its base, metres; NaN when unknown.
    base_z_m : float
        Height of the trunk's base, metres, map frame; NaN when unknown.
    point_count : int
        Map points of the cluster.
    """

    id: int
    x_m: float
    y_m: float
    diameter_m: float
    height_m: float
    base_z_m: float
    point_count: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_m) and math.isfinite(self.y_m)):
            raise ValueError(f"tree {self.id}: x_m and y_m must be finite")
        if self.point_count < 0:
            raise ValueError(f"tree {self.id}: point_count must be >= 0")


def _number(value: float, decimals: int = 6) -> str:
    return "" if math.isnan(value) else f"{value:.{decimals}f}"


def write_reviewed_trees_csv(
    path: Path | str,
    trees: Sequence[ReviewedTree],
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Path:
    """Write ``id,x,y,diameter_m,height_m,base_z_m,points``, one row per tree, by id.

    Metres with 6 decimals; an unknown value is an empty field. ``origin_m`` is added to x, y and
    base_z_m.
    """
    ox, oy, oz = origin_m
    lines = [",".join(REVIEWED_TREE_COLUMNS)]
    for t in sorted(trees, key=lambda t: t.id):
        lines.append(
            f"{t.id},{t.x_m + ox:.6f},{t.y_m + oy:.6f},{_number(t.diameter_m)},"
            f"{_number(t.height_m)},{_number(t.base_z_m + oz)},{t.point_count}"
        )
    return write_atomic(Path(path), ("\n".join(lines) + "\n").encode())


def write_reviewed_trees_geojson(
    path: Path | str,
    trees: Sequence[ReviewedTree],
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    crs: str | None = None,
) -> Path:
    """Write a GeoJSON ``FeatureCollection`` of ``Point`` features ``[x, y]`` (metres, origin
    added, rounded to micrometres as in the CSV) with the properties ``id``, ``diameter_m``, ``height_m``, ``base_z_m``, ``points``
    (null when unknown); a ``"crs"`` member only when ``crs`` is given."""
    if crs is not None and (not isinstance(crs, str) or not crs.strip()):
        raise ValueError(f"crs must be a non-empty string or None, got {crs!r}")
    ox, oy, oz = origin_m

    def value(v: float) -> float | None:
        return None if math.isnan(v) else v

    features = [
        {
            "type": "Feature",
            "geometry": {
                "type": "Point",
                "coordinates": [round(t.x_m + ox, 6), round(t.y_m + oy, 6)],
            },
            "properties": {
                "id": t.id,
                "diameter_m": value(t.diameter_m),
                "height_m": value(t.height_m),
                "base_z_m": value(t.base_z_m + oz),
                "points": t.point_count,
            },
        }
        for t in sorted(trees, key=lambda t: t.id)
    ]
    doc: dict[str, object] = {"type": "FeatureCollection"}
    if crs is not None:
        doc["crs"] = {"type": "name", "properties": {"name": crs}}
    doc["features"] = features
    return write_atomic(Path(path), (json.dumps(doc, indent=1) + "\n").encode())
