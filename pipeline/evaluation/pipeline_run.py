"""Run the pipeline on a simulated sequence folder and score it against the simulator's truth.

This is the one module of :mod:`pipeline.evaluation` that reads files and runs stages; the metrics
themselves (:mod:`~pipeline.evaluation.detection`, :mod:`~pipeline.evaluation.labels`) are pure.

:func:`run_pipeline` does what the app's services do, with the given configurations: open the
folder as ingest does (:func:`pipeline.ingest.open.open_source`), fuse the posed frames, cluster
the map, and label every frame with every *proposed* cluster (a reviewer's "accept all").
:func:`evaluate_run` scores that run:

* detection: proposed clusters, by trunk centre, matched to the ground-truth stems within
  ``match_distance_m`` (Hungarian); recall over the *observable* trees (trunk seen noise-free at
  breast height within the fusion range in at least ``observable_min_frames`` frames); false
  clusters are proposed clusters that match no tree at all;
* DBH errors of the matched observable trees;
* per-frame label errors against the boxes of the seen trunk surface, per range bin.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from pipeline.cluster.geometry import TreeGeometry
from pipeline.cluster.run import ClusterConfig, ClusteringResult
from pipeline.evaluation.detection import dbh_errors, detection_metrics, match_clusters
from pipeline.evaluation.labels import (
    bottom_errors,
    hull_vertices,
    label_errors,
    observable_trees,
)
from pipeline.ingest.open import open_source
from pipeline.ingest.source import SequenceSource
from pipeline.io.sequence.folder import read_sequence_folder
from pipeline.labels import FrameLabel, LabelConfig, prepare_clusters
from pipeline.mapping.fusion import FusionConfig
from pipeline.sim.camera import CameraIntrinsics
from pipeline.sim.scene import Scene
from pipeline.sim.truth import seen_trunks
from pipeline.stages import stage_named

__all__ = ["PipelineRun", "QualityReport", "evaluate_run", "run_pipeline", "tree_foot"]

Log = Callable[[str], None]
#: The ground-truth trunk surface starts this high above the tree's base: the paper's clustering
#: removes everything within 0.5 m of the ground plane (RANSAC distance) with the ground.
GROUND_CLEARANCE_M = 0.5
#: The declared stages :func:`run_pipeline` runs, in order (the reviewer's "accept all" between
#: cluster and labels).
RUN_STAGES = ("fuse", "cluster", "labels")


def _frame(source: SequenceSource, index: int) -> tuple[npt.NDArray[np.float32], None]:
    return source.load_frame(index).points, None


def _points(source: SequenceSource, index: int) -> npt.NDArray[np.float32]:
    return source.load_frame(index).points


def _quiet(_message: str) -> None:
    return None


def tree_foot(geometry: TreeGeometry) -> npt.NDArray[np.float64]:
    """World foot of a measured cluster: trunk centre (x, y) at its base height, shape (3,)."""
    xy = geometry.trunk_xy if geometry.trunk_xy is not None else geometry.box.center[:2]
    return np.array([float(xy[0]), float(xy[1]), geometry.base_z_m])


@dataclass(frozen=True, eq=False)
class PipelineRun:
    """What :func:`run_pipeline` produced (map, clustering, labels of the proposed clusters)."""

    folder: Path
    fusion: FusionConfig
    map_points: npt.NDArray[np.float32]
    clustering: ClusteringResult
    per_frame: tuple[tuple[FrameLabel, ...], ...]
    poses: npt.NDArray[np.float64]
    seconds: dict[str, float] = field(default_factory=dict)


def run_pipeline(
    folder: Path,
    *,
    fusion: FusionConfig,
    cluster: ClusterConfig,
    labels: LabelConfig,
    log: Log = _quiet,
) -> PipelineRun:
    """Open, fuse, cluster and label ``folder`` with the given configurations.

    The stages' functions are those of the declaration (:data:`pipeline.stages.STAGES`), so the
    runner scores what the app runs.
    """
    fuse, cluster_fn, label_fn = (stage_named(n).resolve_function() for n in RUN_STAGES)
    seconds: dict[str, float] = {}
    source = open_source(Path(folder))
    poses = np.asarray(source.poses, dtype=np.float64)
    t0 = time.perf_counter()
    fused = fuse(partial(_frame, source), poses, config=fusion)
    seconds["fuse"] = time.perf_counter() - t0
    log(f"fused {len(poses)} frames: {len(fused.points)} map points ({seconds['fuse']:.0f} s)")
    t0 = time.perf_counter()
    result = cluster_fn(fused.points, cluster)
    seconds["cluster"] = time.perf_counter() - t0
    ids = [c.label for c in result.proposed]
    log(f"clustered: {len(ids)} proposed, {len(result.clusters) - len(ids)} candidates "
        f"({seconds['cluster']:.0f} s)")  # fmt: skip
    t0 = time.perf_counter()
    hulls = prepare_clusters(fused.points, result.labels, ids) if ids else {}
    feet = {c.label: tree_foot(c.geometry) for c in result.proposed}
    per_frame = label_fn(hulls, poses, partial(_points, source), config=labels, feet=feet)
    seconds["labels"] = time.perf_counter() - t0
    return PipelineRun(Path(folder), fusion, fused.points, result, per_frame, poses, seconds)


@dataclass(frozen=True)
class QualityReport:
    """The scores of one run (module docstring); label errors in metres (95th percentiles).

    ``trees`` counts the observable trees, ``gt_trees`` all trees of the plot; ``extra`` counts
    proposed clusters on trees that were not observable (neither found nor false).
    """

    trees: int
    gt_trees: int
    found: int
    recall: float
    proposed: int
    false_clusters: int
    false_rate: float
    extra: int
    candidates: int
    dbh_mae_m: float
    dbh_bias_m: float
    dbh_count: int
    label_err_m_lt5: float
    label_err_m_5_10: float
    label_pairs_lt5: int
    label_missing_lt5: int
    bottom_p95_m: float
    bottom_max_m: float
    bottom_pairs: int
    ground_used: str
    missed_tree_ids: list[int]
    false_cluster_xy: list[list[float]]
    bins: list[dict[str, Any]]
    map_points: int
    frames: int
    seconds: dict[str, float]

    def summary(self) -> dict[str, Any]:
        """Flat figures for a JSON line (no per-bin details; floats rounded)."""
        out = {k: v for k, v in asdict(self).items() if k != "bins"}
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}


def evaluate_run(
    run: PipelineRun,
    scene: Scene,
    *,
    truth_camera: CameraIntrinsics,
    match_distance_m: float = 0.5,
    observable_min_frames: int = 3,
    bins: Sequence[float] = (0.0, 5.0, 10.0, 15.0),
    log: Log = _quiet,
) -> QualityReport:
    """Score ``run`` against ``scene`` (the scene the folder was simulated from).

    The true poses come from the folder's ``ground_truth/poses_true.txt``; the ground-truth ray
    cast uses ``truth_camera`` (e.g. the recording's camera at half resolution) and the fusion's
    range limit.
    """
    gt = read_sequence_folder(run.folder).ground_truth
    if gt is None or gt.poses_true is None:
        raise ValueError(f"{run.folder}: no ground_truth/poses_true.txt (not a simulated plot?)")
    t0 = time.perf_counter()
    seen = seen_trunks(scene, truth_camera, gt.poses_true, range_m=run.fusion.max_range_m,
                       min_height_m=GROUND_CLEARANCE_M)  # fmt: skip
    seconds = {**run.seconds, "truth": time.perf_counter() - t0}
    log(f"ground truth: {len(seen.points)} trees seen ({seconds['truth']:.0f} s)")
    observable = observable_trees(seen.breast_pixels, min_frames=observable_min_frames)
    proposed = run.clustering.proposed
    trees_xy = np.array([[t.x_m, t.y_m] for t in scene.trees]).reshape(-1, 2)
    clusters_xy = np.array([c.geometry.trunk_xy for c in proposed]).reshape(-1, 2)
    matching = match_clusters(clusters_xy, trees_xy, match_distance_m)
    det = detection_metrics(matching, len(proposed), len(trees_xy), observable)
    est = [np.nan if c.geometry.dbh_m is None else c.geometry.dbh_m for c in proposed]
    dbh = dbh_errors(matching, est, [t.dbh_m for t in scene.trees], observable)
    ids = [c.label for c in proposed]
    cluster_tree = {ids[c]: t for c, t in matching.tree_of().items() if t in seen.points}
    evaluation = label_errors(
        run.per_frame,
        cluster_tree,
        {t: hull_vertices(p) for t, p in seen.points.items()},
        gt.poses_true,
        visible=seen.pixels > 0,
        trees=[int(i) for i in np.flatnonzero(observable)],
        bins=bins,
    )
    b = evaluation.bins
    feet = {t: (tree.x_m, tree.y_m, tree.base_z_m) for t, tree in enumerate(scene.trees)}
    bottom, _ = bottom_errors(run.per_frame, cluster_tree, feet, gt.poses_true)
    return QualityReport(
        trees=det.trees,
        gt_trees=len(trees_xy),
        found=det.found,
        recall=det.recall,
        proposed=det.proposed,
        false_clusters=det.false_clusters,
        false_rate=det.false_rate,
        extra=det.extra,
        candidates=len(run.clustering.clusters) - len(proposed),
        dbh_mae_m=dbh.mae_m,
        dbh_bias_m=dbh.bias_m,
        dbh_count=dbh.count,
        label_err_m_lt5=b[0].p95_m,
        label_err_m_5_10=b[1].p95_m if len(b) > 1 else float("nan"),
        label_pairs_lt5=b[0].count,
        label_missing_lt5=b[0].missing,
        bottom_p95_m=float(np.percentile(np.abs(bottom), 95)) if len(bottom) else float("nan"),
        bottom_max_m=float(np.abs(bottom).max()) if len(bottom) else float("nan"),
        bottom_pairs=len(bottom),
        ground_used=run.clustering.ground_used,
        missed_tree_ids=[int(i) for i in matching.misses if observable[i]],
        false_cluster_xy=[
            [round(float(v), 2) for v in clusters_xy[i]] for i in matching.false_positives
        ],
        bins=[asdict(s) for s in b],
        map_points=len(run.map_points),
        frames=len(run.poses),
        seconds={k: round(v, 1) for k, v in seconds.items()},
    )
