"""Clustering runs: each run of a sequence's map is a new ClusterSet; review work carries over.

A run's ``params`` hold the parameters, the ground actually used (``ground_used``: ``"terrain"``
when the RANSAC plane failed its check) and a one-line ``summary`` that says what was found, or
why nothing was.

A new run never touches an earlier run. Decisions made on the previous run (accepted, deleted, or
drawn by hand) are carried to the new run's matching clusters (same tree: their footprints overlap),
and hand-drawn clusters without a match are re-created from the new map's points inside their box.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterSet, ClusterSource, ClusterStatus
from app.services import audit
from app.services.errors import InvalidInput, NotFound
from app.services.sequences import get_sequence
from app.services.storage import sequence_store, storage_errors
from pipeline.cluster.run import ClusterConfig, ClusteringResult, cluster_map
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.ground.ransac import RansacConfig
from pipeline.ground.terrain import TerrainConfig
from pipeline.io.layout import MAP_POINTS_KEY, clusterset_ground_key, clusterset_labels_key

REVIEWED = (ClusterStatus.accepted, ClusterStatus.deleted)
MATCH_MIN_OVERLAP = 0.3


class ClusterParams(BaseModel):
    """Typed parameters of ``map.cluster`` (defaults: the paper's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ground: Literal["ransac", "terrain"] = "ransac"
    ransac_distance_m: float = Field(default=0.5, gt=0)
    ransac_iterations: int = Field(default=1000, ge=1, le=100_000)
    terrain_cell_m: float = Field(default=1.0, gt=0)
    terrain_height_m: float = Field(default=0.15, gt=0)
    eps_m: float = Field(default=0.1, gt=0, le=2.0)
    min_samples: int = Field(default=10, ge=1)
    min_cluster_points: int = Field(default=2000, ge=1)
    min_candidate_points: int = Field(default=100, ge=1)
    seed: int = Field(default=0, ge=0)
    trunks: bool = Field(
        default=True,
        description="Propose only clusters with a trunk (pipeline.cluster.trunk); the others "
        "become candidates. False: the paper's rule, every cluster of min_cluster_points.",
    )

    def to_config(self) -> ClusterConfig:
        try:
            return ClusterConfig(
                ground=self.ground,
                ransac=RansacConfig(
                    distance_m=self.ransac_distance_m,
                    iterations=self.ransac_iterations,
                    seed=self.seed,
                ),
                terrain=TerrainConfig(cell_m=self.terrain_cell_m, height_m=self.terrain_height_m),
                eps_m=self.eps_m,
                min_samples=self.min_samples,
                min_cluster_points=self.min_cluster_points,
                min_candidate_points=self.min_candidate_points,
                trunks=self.trunks,
            )
        except ValueError as exc:
            raise InvalidInput(str(exc)) from exc


def latest_cluster_set(session: Session, *, sequence_id: int) -> ClusterSet | None:
    return session.exec(
        select(ClusterSet)
        .where(ClusterSet.sequence_id == sequence_id)
        .order_by(col(ClusterSet.id).desc())
        .limit(1)
    ).first()


def get_cluster_set(session: Session, *, cluster_set_id: int) -> ClusterSet:
    row = session.get(ClusterSet, cluster_set_id)
    if row is None:
        raise NotFound(f"cluster set {cluster_set_id} not found")
    return row


def list_clusters(session: Session, *, cluster_set_id: int) -> list[Cluster]:
    return list(
        session.exec(
            select(Cluster)
            .where(Cluster.cluster_set_id == cluster_set_id)
            .order_by(col(Cluster.label))
        )
    )


def cluster_sequence(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    params: ClusterParams,
    actor_id: int | None,
    job_id: int | None = None,
) -> ClusterSet:
    """Cluster the sequence's map into a new ClusterSet, carrying over earlier review. Commits."""
    sequence = get_sequence(session, sequence_id=sequence_id)
    if sequence.map_point_count == 0:
        raise InvalidInput(f"sequence {sequence.name!r} has no map yet; run `arborist fuse` first")
    store = sequence_store(data_dir, sequence)
    config = params.to_config()
    with storage_errors():
        points = np.asarray(store.read(MAP_POINTS_KEY), dtype=np.float64)
    try:
        result = cluster_map(points, config)
    except ValueError as exc:
        raise InvalidInput(f"clustering {sequence.name!r}: {exc}") from exc
    previous = latest_cluster_set(session, sequence_id=sequence_id)
    labels = result.labels.copy()
    cluster_set = ClusterSet(
        sequence_id=sequence_id,
        algorithm="dbscan",
        params={
            **params.model_dump(),
            "map_sha256": sequence.map_params.get("sha256"),
            "ground_used": result.ground_used,  # "terrain" when the RANSAC plane was rejected
            "summary": result.summary(config),
        },
        parent_id=previous.id if previous else None,
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(cluster_set)
    session.flush()
    if cluster_set.id is None:
        raise RuntimeError("cluster set without id")
    rows = [_row(cluster_set.id, s.label, s, result) for s in result.clusters]
    carried = _carry_over(session, previous, rows, points, labels, result, cluster_set.id)
    cluster_set.cluster_count = len(rows)
    for row in rows:
        session.add(row)
    written: list[str] = []
    try:
        with storage_errors():
            for key, array in (
                (clusterset_labels_key(cluster_set.id), labels),
                (clusterset_ground_key(cluster_set.id), result.ground),
            ):
                store.write(key, array)
                written.append(key)
        audit.record(
            session,
            user_id=actor_id,
            action="clusterset.create",
            object_type="cluster_set",
            object_id=cluster_set.id,
            after={
                "sequence_id": sequence_id,
                "proposed": sum(r.status == ClusterStatus.proposed for r in rows),
                "candidates": sum(r.status == ClusterStatus.candidate for r in rows),
                "summary": cluster_set.params["summary"],
                **carried,
            },
        )
        session.commit()
    except BaseException:
        session.rollback()
        for key in written:
            store.delete(key, missing_ok=True)
        raise
    session.refresh(cluster_set)
    return cluster_set


def _row(cluster_set_id: int, label: int, summary: Any, result: ClusteringResult) -> Cluster:
    g = summary.geometry
    box = g.box
    status = ClusterStatus.candidate if summary.is_candidate else ClusterStatus.proposed
    return Cluster(
        cluster_set_id=cluster_set_id,
        label=label,
        status=status,
        run_status=status,
        source=ClusterSource.auto,
        box_cx=box.x, box_cy=box.y, box_cz=box.z,
        box_dx=box.dx, box_dy=box.dy, box_dz=box.dz, box_yaw=box.yaw,
        point_count=summary.point_count,
        diameter_m=g.dbh_m,
        height_m=g.height_m,
        trunk_x_m=None if g.trunk_xy is None else float(g.trunk_xy[0]),
        trunk_y_m=None if g.trunk_xy is None else float(g.trunk_xy[1]),
        base_z_m=g.base_z_m,
    )  # fmt: skip


def footprint_overlap(a: Box3D, b: Box3D) -> float:
    """Overlap of two upright boxes' x-y footprints, relative to the smaller footprint (0..1)."""
    ax0, ax1, ay0, ay1 = a.x - a.dx / 2, a.x + a.dx / 2, a.y - a.dy / 2, a.y + a.dy / 2
    bx0, bx1, by0, by1 = b.x - b.dx / 2, b.x + b.dx / 2, b.y - b.dy / 2, b.y + b.dy / 2
    w = max(0.0, min(ax1, bx1) - max(ax0, bx0))
    h = max(0.0, min(ay1, by1) - max(ay0, by0))
    smaller = min(a.dx * a.dy, b.dx * b.dy)
    return (w * h) / smaller if smaller > 0 else 0.0


def _box(c: Cluster) -> Box3D:
    return Box3D(c.box_cx, c.box_cy, c.box_cz, c.box_dx, c.box_dy, c.box_dz, c.box_yaw)


def _carry_over(
    session: Session,
    previous: ClusterSet | None,
    rows: list[Cluster],
    points: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int32],
    result: ClusteringResult,
    cluster_set_id: int,
) -> dict[str, int]:
    """Copy review decisions of ``previous`` onto ``rows`` (in place); re-create drawn clusters."""
    counts = {"carried": 0, "redrawn": 0, "unmatched": 0}
    if previous is None or previous.id is None:
        return counts
    old = [  # rows without points (merged away, undone drawings) carry nothing
        c for c in list_clusters(session, cluster_set_id=previous.id)
        if (c.status in REVIEWED or c.source == ClusterSource.manual) and c.point_count > 0
    ]  # fmt: skip
    taken: set[int] = set()
    next_label = len(rows)
    for o in old:
        best, best_overlap = None, MATCH_MIN_OVERLAP
        for i, r in enumerate(rows):
            if i in taken or r.source == ClusterSource.manual:
                continue
            overlap = footprint_overlap(_box(o), _box(r))
            if overlap >= best_overlap:
                best, best_overlap = i, overlap
        if best is not None:
            taken.add(best)
            _inherit(rows[best], o)
            counts["carried"] += 1
        elif o.source == ClusterSource.manual:
            row = _redraw(o, points, labels, result, cluster_set_id, next_label)
            if row is None:
                counts["unmatched"] += 1
                continue
            rows.append(row)
            next_label += 1
            counts["redrawn"] += 1
        else:
            counts["unmatched"] += 1
    return counts


def _inherit(row: Cluster, old: Cluster) -> None:
    if old.status in REVIEWED:
        row.status = old.status
    row.reviewed_by_id = old.reviewed_by_id
    row.reviewed_at = old.reviewed_at
    row.carried_from_id = old.id


def _redraw(
    old: Cluster,
    points: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int32],
    result: ClusteringResult,
    cluster_set_id: int,
    label: int,
) -> Cluster | None:
    inside = _box(old).contains(points) & ~result.ground & (labels < 0)
    if not np.any(inside):
        return None
    labels[inside] = label
    box = axis_aligned_from_points(points[inside])
    row = Cluster(
        cluster_set_id=cluster_set_id,
        label=label,
        status=old.status,
        source=ClusterSource.manual,
        box_cx=box.x, box_cy=box.y, box_cz=box.z,
        box_dx=box.dx, box_dy=box.dy, box_dz=box.dz, box_yaw=box.yaw,
        point_count=int(inside.sum()),
        diameter_m=old.diameter_m,
        height_m=box.dz,
    )  # fmt: skip
    _inherit(row, old)
    return row


class ClusterJobParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    cluster: ClusterParams = Field(default_factory=ClusterParams)


def list_cluster_sets(session: Session, *, sequence_id: int) -> list[ClusterSet]:
    return list(
        session.exec(
            select(ClusterSet)
            .where(ClusterSet.sequence_id == sequence_id)
            .order_by(col(ClusterSet.id))
        )
    )
