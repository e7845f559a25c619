"""Moved to :mod:`app.services.review.edits`; this re-export goes in a later release (ADR 0009)."""

from app.services.review.edits import (
    KMEANS_ITERATIONS,
    MAX_ABS_COORDINATE_M,
    MAX_DRAWN_BOX_SIDE_M,
    MAX_PARTS,
    box3d,
    draw_cluster,
    draw_cluster_from_points,
    fit_box,
    kmeans_xy,
    merge_clusters,
    split_cluster,
)

__all__ = [
    "KMEANS_ITERATIONS",
    "MAX_ABS_COORDINATE_M",
    "MAX_DRAWN_BOX_SIDE_M",
    "MAX_PARTS",
    "box3d",
    "draw_cluster",
    "draw_cluster_from_points",
    "fit_box",
    "kmeans_xy",
    "merge_clusters",
    "split_cluster",
]
