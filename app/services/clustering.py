"""Clustering runs: each run of a sequence's map is a new ClusterSet; review work carries over.

A run's ``params`` hold the parameters, the ground actually used (``ground_used``: ``"terrain"``
when the RANSAC plane failed its check) and a one-line ``summary`` that says what was found, or
why nothing was.

Far trees (issue 11): with ``far_range_m`` set (default 15 m) and a pinhole camera in the
sequence's calibration, the run also passes over the frames once for the long-range evidence map
(:mod:`pipeline.cluster.far_run`) and adds every tree it shows to that range that the fused map's
clusters do not hold as a proposed cluster without map points: its box is the trunk's cylinder
(centre, diameter, ground to top, measured from its nearest views), its ``point_count`` the
long-range map's points that measured it. ``params["far_trees"]`` counts them, and the summary
says so (or why the pass was skipped).

A new run never touches an earlier run. Decisions made on the previous run (accepted, deleted, or
drawn by hand) are carried to the new run's matching clusters (same tree: their footprints overlap),
and hand-drawn clusters without a match are re-created from the new map's points inside their box.

:func:`cluster_from_tree_map` makes a run (``algorithm="tree_map"``) whose proposed clusters are the
trees of a track run's tree map (:mod:`pipeline.cluster.seed`), marked with their source in
``params["source"]`` ("tree map of track run N, model X"); review work carries over the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session, col, select

from app.models import Cluster, ClusterSet, ClusterSource, ClusterStatus, Sequence, TrackRun
from app.models.cluster import box_columns
from app.services import audit
from app.services.errors import InvalidInput, NotFound
from app.services.sequences import get_sequence
from app.services.storage import ProgressCallback, sequence_store, storage_errors
from pipeline.cluster.carry import plan_carry_over, redrawn_points
from pipeline.cluster.far import FarCamera, FarConfig, FarTree
from pipeline.cluster.far_run import find_far_trees
from pipeline.cluster.run import ClusterConfig, ClusteringResult, cluster_map, remove_ground
from pipeline.cluster.seed import SeedConfig, SeededTree, clusters_from_tree_map
from pipeline.executor import Executor
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.ground.ransac import RansacConfig
from pipeline.ground.terrain import TerrainConfig
from pipeline.store.arraystore import ArrayStore
from pipeline.store.frames import StoredFrames
from pipeline.store.layout import (
    MAP_POINTS_KEY,
    POSES_KEY,
    clusterset_ground_key,
    clusterset_labels_key,
)

REVIEWED = (ClusterStatus.accepted, ClusterStatus.deleted)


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
    far_range_m: float | None = Field(
        default=15.0,
        gt=0,
        le=40.0,
        description="Also find the trees the frames show to this horizontal range (m) that the "
        "fused map does not hold (pipeline.cluster.far); None: only the fused map's clusters.",
    )

    def far_config(self) -> FarConfig | None:
        if self.far_range_m is None:
            return None
        try:
            return FarConfig(max_range_m=self.far_range_m)
        except ValueError as exc:
            raise InvalidInput(str(exc)) from exc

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
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> ClusterSet:
    """Cluster the sequence's map into a new ClusterSet, carrying over earlier review. Commits.

    ``executor`` and ``on_progress`` serve the pass over the frames of far discovery (module
    docstring).
    """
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
    far, far_note = _far_trees(store, sequence, params, result, executor, on_progress)
    previous = latest_cluster_set(session, sequence_id=sequence_id)
    labels = result.labels.copy()
    summary = f"{result.summary(config)}; {far_note}"
    if far:
        notes = "".join(f"; {n}" for n in result.notes)
        summary = (f"{len(result.proposed) + len(far)} proposed, "
                   f"{len(result.clusters) - len(result.proposed)} candidates "
                   f"(ground: {result.ground_used}{notes}); {far_note}")  # fmt: skip
    cluster_set = ClusterSet(
        sequence_id=sequence_id,
        algorithm="dbscan",
        params={
            **params.model_dump(),
            "map_sha256": sequence.map_params.get("sha256"),
            "ground_used": result.ground_used,  # "terrain" when the RANSAC plane was rejected
            "far_trees": len(far),
            "summary": summary,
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
    rows += [_far_row(cluster_set.id, len(result.clusters) + i, t) for i, t in enumerate(far)]
    carried = _carry_over(session, previous, rows, points, labels, result.ground, cluster_set.id)
    return _store_run(
        session, store=store, cluster_set=cluster_set, rows=rows, labels=labels,
        ground=result.ground, audit_extra=carried, actor_id=actor_id,
    )  # fmt: skip


def _far_trees(
    store: ArrayStore,
    sequence: Sequence,
    params: ClusterParams,
    result: ClusteringResult,
    executor: Executor | None,
    on_progress: ProgressCallback | None,
) -> tuple[tuple[FarTree, ...], str]:
    """The far trees of the sequence's frames (module docstring) and the summary's note."""
    far_config = params.far_config()
    if far_config is None:
        return (), "far discovery off"
    calib = sequence.calibration
    needed = ("fx", "fy", "cx", "cy", "image_width", "image_height")
    if sequence.frame_count == 0 or any(calib.get(k) is None for k in needed):
        return (), "far discovery skipped: the sequence has no pinhole frames"
    camera = FarCamera(
        fx_px=float(calib["fx"]), fy_px=float(calib["fy"]), cx_px=float(calib["cx"]),
        cy_px=float(calib["cy"]), width_px=int(calib["image_width"]),
        height_px=int(calib["image_height"]),
        stereo_baseline_m=float(calib.get("baseline") or 0.12),
    )  # fmt: skip
    known = [c for c in result.clusters if c.geometry.trunk_xy is not None]
    known_xy = np.array([c.geometry.trunk_xy for c in known]).reshape(-1, 2)
    radius = np.array([max(c.geometry.box.dx, c.geometry.box.dy) / 2 for c in known])
    with storage_errors():
        poses = np.asarray(store.read(POSES_KEY), dtype=np.float64)
        try:
            found = find_far_trees(
                StoredFrames(str(store.root)).points, poses, camera, known_xy=known_xy,
                known_radius_m=radius, config=far_config, executor=executor,
                on_progress=on_progress,
            )  # fmt: skip
        except ValueError as exc:
            raise InvalidInput(f"far discovery on {sequence.name!r}: {exc}") from exc
    return found.trees, (
        f"{len(found.trees)} far trees to {far_config.max_range_m:g} m added "
        f"(long-range map of {found.frames_used} frames)"
    )


def _far_row(cluster_set_id: int, label: int, tree: FarTree) -> Cluster:
    """A proposed cluster for a far tree: no map points, its box the trunk's cylinder's."""
    height = tree.top_z_m - tree.base_z_m
    x, y = (float(v) for v in tree.centre_xy)
    return Cluster(
        cluster_set_id=cluster_set_id,
        label=label,
        status=ClusterStatus.proposed,
        run_status=ClusterStatus.proposed,
        source=ClusterSource.auto,
        **box_columns(Box3D(x, y, tree.base_z_m + height / 2,
                            tree.diameter_m, tree.diameter_m, height, 0.0)),
        point_count=tree.point_count,
        diameter_m=tree.diameter_m,
        height_m=height,
        trunk_x_m=x,
        trunk_y_m=y,
        base_z_m=tree.base_z_m,
    )  # fmt: skip


def _store_run(
    session: Session,
    *,
    store: ArrayStore,
    cluster_set: ClusterSet,
    rows: list[Cluster],
    labels: npt.NDArray[np.int32],
    ground: npt.NDArray[np.bool_],
    audit_extra: dict[str, Any],
    actor_id: int | None,
) -> ClusterSet:
    """Add the run's rows, write its labels and ground, audit and commit; on any failure roll
    back and delete what was written."""
    if cluster_set.id is None:
        raise RuntimeError("cluster set without id")
    cluster_set.cluster_count = len(rows)
    for row in rows:
        session.add(row)
    written: list[str] = []
    try:
        with storage_errors():
            for key, array in (
                (clusterset_labels_key(cluster_set.id), labels),
                (clusterset_ground_key(cluster_set.id), ground),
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
                "sequence_id": cluster_set.sequence_id,
                "proposed": sum(r.status == ClusterStatus.proposed for r in rows),
                "candidates": sum(r.status == ClusterStatus.candidate for r in rows),
                "summary": cluster_set.params["summary"],
                **audit_extra,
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
    status = ClusterStatus.candidate if summary.is_candidate else ClusterStatus.proposed
    row = Cluster(
        cluster_set_id=cluster_set_id,
        label=label,
        status=status,
        run_status=status,
        source=ClusterSource.auto,
        **box_columns(g.box),
        point_count=summary.point_count,
        diameter_m=g.dbh_m,
        height_m=g.height_m,
        trunk_x_m=None if g.trunk_xy is None else float(g.trunk_xy[0]),
        trunk_y_m=None if g.trunk_xy is None else float(g.trunk_xy[1]),
        base_z_m=g.base_z_m,
    )
    return row


def _carry_over(
    session: Session,
    previous: ClusterSet | None,
    rows: list[Cluster],
    points: npt.NDArray[np.float64],
    labels: npt.NDArray[np.int32],
    ground: npt.NDArray[np.bool_],
    cluster_set_id: int,
) -> dict[str, int]:
    """Copy review decisions of ``previous`` onto ``rows`` (in place); re-create drawn clusters.

    Plan (:func:`pipeline.cluster.carry.plan_carry_over`), then apply: matched rows inherit the
    decision; unmatched hand-drawn clusters are redrawn from the new map (appended to ``rows``,
    their points labelled in ``labels``).
    """
    counts = {"carried": 0, "redrawn": 0, "unmatched": 0}
    if previous is None or previous.id is None:
        return counts
    old = [  # rows without points (merged away, undone drawings) carry nothing
        c for c in list_clusters(session, cluster_set_id=previous.id)
        if (c.status in REVIEWED or c.source == ClusterSource.manual) and c.point_count > 0
    ]  # fmt: skip
    plan = plan_carry_over(
        [o.box3d for o in old],
        [r.box3d for r in rows],
        new_is_manual=[r.source == ClusterSource.manual for r in rows],
    )
    for o, i in plan.matches:
        _inherit(rows[i], old[o])
    counts["carried"] = len(plan.matches)
    next_label = len(rows)
    for o in plan.unmatched:
        row = None
        if old[o].source == ClusterSource.manual:
            row = _redraw(old[o], points, labels, ground, cluster_set_id, next_label)
        if row is None:
            counts["unmatched"] += 1
            continue
        rows.append(row)
        next_label += 1
        counts["redrawn"] += 1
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
    ground: npt.NDArray[np.bool_],
    cluster_set_id: int,
    label: int,
) -> Cluster | None:
    inside = redrawn_points(old.box3d, points, labels, ground)
    if not np.any(inside):
        return None
    labels[inside] = label
    box = axis_aligned_from_points(points[inside])
    row = Cluster(
        cluster_set_id=cluster_set_id,
        label=label,
        status=old.status,
        source=ClusterSource.manual,
        **box_columns(box),
        point_count=int(inside.sum()),
        diameter_m=old.diameter_m,
        height_m=box.dz,
    )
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


class SeedParams(BaseModel):
    """Typed parameters of a run seeded by a tree map (:class:`pipeline.cluster.seed.SeedConfig`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    ground: Literal["ransac", "terrain"] = "ransac"
    margin_m: float = Field(default=0.1, ge=0, description="Added to each trunk's radius, m.")
    min_height_m: float = Field(default=0.0, description="Lowest height above the ground, m.")
    max_height_m: float | None = Field(default=None, description="Highest; None: no limit, m.")
    min_points: int = Field(default=50, ge=1, description="Trees with fewer points are skipped.")

    def to_config(self) -> SeedConfig:
        try:
            return SeedConfig(
                margin_m=self.margin_m, min_height_m=self.min_height_m,
                max_height_m=self.max_height_m, min_points=self.min_points,
            )  # fmt: skip
        except ValueError as exc:
            raise InvalidInput(str(exc)) from exc


class SeedJobParams(BaseModel):
    """Typed parameters of ``map.seed_review``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1)
    track_run_id: int | None = Field(default=None, ge=1, description="Default: the latest.")
    seed: SeedParams = Field(default_factory=SeedParams)


def _track_run(session: Session, *, sequence: Sequence, track_run_id: int | None) -> TrackRun:
    if track_run_id is None:
        run = session.exec(
            select(TrackRun)
            .where(TrackRun.sequence_id == sequence.id)
            .order_by(col(TrackRun.id).desc())
            .limit(1)
        ).first()
        if run is None:
            raise InvalidInput(
                f"sequence {sequence.name!r} has no track run; run `arborist track "
                f"{sequence.name} --model NAME` first"
            )
        return run
    run = session.get(TrackRun, track_run_id)
    if run is None:
        raise NotFound(f"track run {track_run_id} not found")
    if run.sequence_id != sequence.id:
        raise InvalidInput(f"track run {track_run_id} is not of sequence {sequence.name!r}")
    return run


def cluster_from_tree_map(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    track_run_id: int | None = None,
    params: SeedParams | None = None,
    actor_id: int | None,
    job_id: int | None = None,
) -> ClusterSet:
    """A new run whose proposed clusters are the trees of a track run's tree map. Commits.

    Each mapped tree becomes a proposed cluster (source ``model``) of the map's points within its
    trunk circle and height range (:func:`pipeline.cluster.seed.clusters_from_tree_map`), so a
    reviewer only corrects; the run's ``params["source"]`` names the track run and its model.
    ``track_run_id`` defaults to the sequence's latest track run. Review work of the previous run
    carries over as for :func:`cluster_sequence`.
    """
    params = params or SeedParams()
    config = params.to_config()
    sequence = get_sequence(session, sequence_id=sequence_id)
    if sequence.map_point_count == 0:
        raise InvalidInput(f"sequence {sequence.name!r} has no map yet; run `arborist fuse` first")
    track_run = _track_run(session, sequence=sequence, track_run_id=track_run_id)
    store = sequence_store(data_dir, sequence)
    with storage_errors():
        points = np.asarray(store.read(MAP_POINTS_KEY), dtype=np.float64)
        tree_map = np.asarray(store.read(track_run.tree_map_key), dtype=np.float64)
    try:
        ground = remove_ground(points, ClusterParams(ground=params.ground).to_config())
        heights = points[:, 2] - ground.height(points[:, :2])
        seeded = clusters_from_tree_map(
            points, ground=ground.mask, height_m=heights, tree_map=tree_map, config=config
        )
    except ValueError as exc:
        raise InvalidInput(
            f"seeding {sequence.name!r} from track run {track_run.id}: {exc}"
        ) from exc
    source = f"tree map of track run {track_run.id}, model {track_run.detector}"
    previous = latest_cluster_set(session, sequence_id=sequence_id)
    cluster_set = ClusterSet(
        sequence_id=sequence_id,
        algorithm="tree_map",
        params={
            **params.model_dump(),
            "source": source,
            "track_run_id": track_run.id,
            "detector": track_run.detector,
            "tree_ids": [t.tree_id for t in seeded.trees],  # by label
            "skipped_tree_ids": list(seeded.skipped_tree_ids),
            "map_sha256": sequence.map_params.get("sha256"),
            "ground_used": ground.method,
            "summary": f"{seeded.summary()} ({source}; ground: {ground.method})",
        },
        parent_id=previous.id if previous else None,
        job_id=job_id,
        created_by_id=actor_id,
    )
    session.add(cluster_set)
    session.flush()
    if cluster_set.id is None:
        raise RuntimeError("cluster set without id")
    by_id = {int(row[0]): row for row in tree_map}
    base_z = ground.height(tree_map[:, 1:3]) if len(tree_map) else np.zeros(0)
    base_by_id = dict(zip(by_id, (float(z) for z in base_z), strict=True))
    rows = [_seeded_row(cluster_set.id, t, by_id[t.tree_id], base_by_id[t.tree_id])
            for t in seeded.trees]  # fmt: skip
    labels = seeded.labels.copy()
    carried = _carry_over(session, previous, rows, points, labels, ground.mask, cluster_set.id)
    return _store_run(
        session, store=store, cluster_set=cluster_set, rows=rows, labels=labels,
        ground=ground.mask, audit_extra={"source": source, **carried}, actor_id=actor_id,
    )  # fmt: skip


def _seeded_row(cluster_set_id: int, tree: SeededTree, row: Any, base_z_m: float) -> Cluster:
    box = tree.box
    cluster = Cluster(
        cluster_set_id=cluster_set_id,
        label=tree.label,
        status=ClusterStatus.proposed,
        run_status=ClusterStatus.proposed,
        source=ClusterSource.model,
        **box_columns(box),
        point_count=tree.point_count,
        diameter_m=float(row[3]),
        height_m=box.dz,
        trunk_x_m=float(row[1]),
        trunk_y_m=float(row[2]),
        base_z_m=base_z_m,
    )
    return cluster
