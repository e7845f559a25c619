"""Acceptance on a small simulated plot: the pipeline with the app's default parameters.

A short walk (10 m) between two rows of trees with bushes and fallen logs around, simulated at
reduced resolution, goes through fusion, clustering and labels with ``FuseParams()``,
``ClusterParams()`` and ``LabelParams()`` converted as the services convert them (every proposed
cluster accepted). Every observable tree must be found (recall >= 0.97 on this plot means all of
them), no proposed cluster may be false, and the per-frame labels of trees nearer than 5 m must lie
within 0.1 m of the ground-truth boxes. The label error of a (frame, tree) pair is
``max(|dcx|, |dcy|, |ddx|, |ddy|)``: the largest absolute difference of the box centres' x and y
and of the x and y extents, in the camera frame of that frame (label: estimated pose and fused
map; truth: true pose and the tree's seen trunk surface, :mod:`pipeline.evaluation.labels`); the
test bounds its 95th percentile over the pairs nearer than 5 m. The full-plot figures come from
``benchmarks/quality.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from app.services.clustering import ClusterParams
from app.services.labeling import LabelParams
from app.services.mapping import FuseParams
from pipeline.evaluation.pipeline_run import QualityReport, evaluate_run, run_pipeline
from pipeline.labels import LabelConfig
from pipeline.mapping.fusion import FusionConfig
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, build_scene, generate_sequence

WIDTH, HEIGHT = 640, 360
SMALL_PLOT = SimConfig(
    seed=3,
    scene=SceneConfig(layout="rows", plot_size_m=14.0, row_spacing_m=5.0, row_tree_spacing_m=3.0),
    camera=CameraIntrinsics().resized(WIDTH, HEIGHT),
    frame_stride=10,
    write_colors=False,
    write_labels=False,
)


def _defaults() -> tuple[FusionConfig, LabelConfig]:
    fuse, label = FuseParams(), LabelParams()
    fusion = FusionConfig(
        voxel_m=fuse.voxel_m,
        max_range_m=fuse.max_range_m,
        min_range_m=fuse.min_range_m,
        min_observations=fuse.min_observations,
        weighting=fuse.weighting,  # type: ignore[arg-type]
    )
    return fusion, LabelConfig(max_range_m=label.max_range_m,
                               min_points_inside=label.min_points_inside)  # fmt: skip


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> QualityReport:
    folder = Path(tmp_path_factory.mktemp("quality")) / "plot"
    generate_sequence(folder, SMALL_PLOT, workers=2)
    fusion, labels = _defaults()
    run = run_pipeline(folder, fusion=fusion, cluster=ClusterParams().to_config(), labels=labels)
    truth = SMALL_PLOT.camera.resized(WIDTH // 2, HEIGHT // 2)
    return evaluate_run(run, build_scene(SMALL_PLOT), truth_camera=truth)


def test_every_tree_is_found_and_no_cluster_is_false(report: QualityReport) -> None:
    assert report.trees >= 6, report.summary()
    assert report.recall >= 0.97, report.summary()
    assert report.false_clusters == 0, report.summary()
    assert report.ground_used == "ransac", report.summary()  # the plane passed its check


def test_labels_of_near_trees_lie_within_a_decimetre(report: QualityReport) -> None:
    assert report.label_pairs_lt5 > 50, report.summary()
    assert report.label_err_m_lt5 < 0.1, report.summary()


def test_boxes_stand_on_the_ground(report: QualityReport) -> None:
    # Every matched label's bottom against the simulator's ground height under its tree, in the
    # frame's true camera frame (pose drift included).
    assert report.bottom_pairs >= report.label_pairs_lt5, report.summary()
    assert report.bottom_max_m <= 0.1, report.summary()
