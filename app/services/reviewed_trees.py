"""The tree map of a sequence's review: its accepted clusters as trees, written as CSV and GeoJSON.

A map-only recording (a TLS / ALS plot or a SLAM map) ends here: ingested, clustered, reviewed,
exported as ``tree_map.csv`` and ``tree_map.geojson`` (:mod:`pipeline.io.formats.reviewed_trees`).
Any sequence can be exported this way; the tracker's tree map (``arborist track``) is the
detector's counterpart.
"""

from __future__ import annotations

import math
from pathlib import Path

from sqlmodel import Session

from app.models import ClusterStatus, Sequence
from app.services.clustering import latest_cluster_set, list_clusters
from app.services.errors import InvalidInput
from app.services.sequences import get_sequence
from pipeline.io.formats.reviewed_trees import (
    ReviewedTree,
    write_reviewed_trees_csv,
    write_reviewed_trees_geojson,
)

TREE_MAP_CSV = "tree_map.csv"
TREE_MAP_GEOJSON = "tree_map.geojson"


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def map_origin(sequence: Sequence) -> tuple[float, float, float]:
    """The origin the sequence's map is stored relative to (zero unless a map-only recording
    was shifted; see :mod:`pipeline.io.formats.map_cloud`)."""
    raw = sequence.map_params.get("origin_m") if isinstance(sequence.map_params, dict) else None
    if isinstance(raw, list) and len(raw) == 3:
        return (float(raw[0]), float(raw[1]), float(raw[2]))
    return (0.0, 0.0, 0.0)


def reviewed_trees(session: Session, *, sequence_id: int) -> list[ReviewedTree]:
    """The accepted clusters of the sequence's latest clustering run, as trees (map frame).

    Raises
    ------
    InvalidInput
        No clustering run yet, or no accepted cluster in the latest one.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    run = latest_cluster_set(session, sequence_id=sequence_id)
    if run is None or run.id is None:
        raise InvalidInput(
            f"sequence {sequence.name!r} has no cluster run yet; run `arborist cluster "
            f"{sequence.name}`"
        )
    accepted = [
        c for c in list_clusters(session, cluster_set_id=run.id)
        if c.status == ClusterStatus.accepted
    ]  # fmt: skip
    if not accepted:
        raise InvalidInput(
            f"run {run.id} of {sequence.name!r} has no accepted clusters; review it first"
        )
    return [
        ReviewedTree(
            id=int(c.id or 0),
            x_m=float(c.trunk_x_m if c.trunk_x_m is not None else c.box_cx),
            y_m=float(c.trunk_y_m if c.trunk_y_m is not None else c.box_cy),
            diameter_m=_nan(c.diameter_m),
            height_m=_nan(c.height_m),
            base_z_m=_nan(c.base_z_m),
            point_count=int(c.point_count),
        )
        for c in accepted
    ]


def export_tree_map(
    session: Session, *, sequence_id: int, out_dir: Path, crs: str | None = None
) -> tuple[int, list[Path]]:
    """Write ``tree_map.csv`` and ``tree_map.geojson`` of the reviewed trees into ``out_dir``
    (created); coordinates are the recording's own (the map's origin added back).

    Returns
    -------
    count : int
        Trees written.
    paths : list of Path
        The two files.
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    trees = reviewed_trees(session, sequence_id=sequence_id)
    origin = map_origin(sequence)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidInput(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    try:
        paths = [
            write_reviewed_trees_csv(out / TREE_MAP_CSV, trees, origin),
            write_reviewed_trees_geojson(out / TREE_MAP_GEOJSON, trees, origin, crs=crs),
        ]
    except ValueError as exc:
        raise InvalidInput(str(exc)) from exc
    return len(trees), paths
