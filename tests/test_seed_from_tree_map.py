"""A tree map seeds a review: mapped trunks cut their trees out of the map (issue 13, item 9)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session

from app.cli.main import main
from app.jobs.worker import Worker
from app.models import ClusterSource, ClusterStatus, JobStatus, Role, Sequence
from app.runtime import Runtime
from app.services import clustering as clustering_service
from app.services import jobs as job_service
from app.services import tracking as tracking_service
from app.services.errors import InvalidInput, NotFound
from app.settings import get_settings
from pipeline.cluster.seed import SeedConfig, clusters_from_tree_map
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import MAP_POINTS_KEY, clusterset_labels_key
from tests.test_tracking_service import WORLD, scripted

ANGLES = np.deg2rad(np.arange(0, 360, 15))  # 24 per ring, the four axis directions among them
RING_Z = 0.05 + 0.1 * np.arange(30)  # 0.05 .. 2.95 m


def _row(tree_id: int, x: float, y: float, d: float) -> list[float]:
    return [tree_id, x, y, d, 0.01, 5, 0, 4]


def test_points_within_circle_and_height_are_the_tree_and_its_box() -> None:
    # tree 7 at (0, 0), d 0.2 -> radius 0.1 + margin 0.05 = 0.15; tree 9 at (1, 0), d 0.4 -> 0.25
    points = np.array([
        [0.10, 0.0, 1.0],   # 0: tree 7
        [-0.14, 0.0, 2.0],  # 1: tree 7 (inside 0.15)
        [0.0, 0.16, 1.0],   # 2: outside both circles
        [0.0, 0.0, 0.0],    # 3: inside, but ground
        [0.0, 0.05, 3.5],   # 4: inside, above max_height_m
        [0.0, -0.05, 0.2],  # 5: inside, below min_height_m
        [0.8, 0.0, 1.5],    # 6: tree 9 (0.20 from its centre)
        [1.2, 0.1, 0.5],    # 7: tree 9
        [5.0, 5.0, 1.0],    # 8: nowhere
    ])  # fmt: skip
    ground = np.zeros(9, dtype=bool)
    ground[3] = True
    heights = points[:, 2].copy()
    tree_map = np.array([_row(7, 0, 0, 0.2), _row(9, 1, 0, 0.4), _row(11, 3, 3, 0.3)])
    cfg = SeedConfig(margin_m=0.05, min_height_m=0.3, max_height_m=3.0, min_points=2)
    result = clusters_from_tree_map(
        points, ground=ground, height_m=heights, tree_map=tree_map, config=cfg
    )
    assert result.labels.tolist() == [0, 0, -1, -1, -1, -1, 1, 1, -1]
    assert [(t.label, t.tree_id, t.point_count) for t in result.trees] == [(0, 7, 2), (1, 9, 2)]
    assert result.skipped_tree_ids == (11,)  # no points at all
    b = result.trees[0].box
    np.testing.assert_allclose(
        [b.x, b.y, b.z, b.dx, b.dy, b.dz, b.yaw], [-0.02, 0, 1.5, 0.24, 0, 1, 0], atol=1e-12
    )
    b = result.trees[1].box
    np.testing.assert_allclose([b.x, b.y, b.z, b.dx, b.dy, b.dz], [1.0, 0.05, 1.0, 0.4, 0.1, 1.0])
    assert result.summary() == "2 of 3 mapped trees proposed, 1 skipped for too few map points"


def test_a_shared_point_goes_to_the_nearer_tree_and_small_trees_are_skipped() -> None:
    # circles of radius 0.6 at x = 0 and x = 1 overlap between 0.4 and 0.6
    points = np.array([[0.45, 0, 1], [0.55, 0, 1], [0.0, 0, 1], [1.0, 0, 1], [1.1, 0, 1]])
    tree_map = np.array([_row(1, 0, 0, 1.0), _row(2, 1, 0, 1.0)])
    result = clusters_from_tree_map(
        points, ground=np.zeros(5, bool), height_m=points[:, 2], tree_map=tree_map,
        config=SeedConfig(margin_m=0.1, min_points=1),
    )  # fmt: skip
    assert result.labels.tolist() == [0, 1, 0, 1, 1]
    fewer = clusters_from_tree_map(
        points, ground=np.zeros(5, bool), height_m=points[:, 2], tree_map=tree_map,
        config=SeedConfig(margin_m=0.1, min_points=3),
    )  # fmt: skip
    assert fewer.labels.tolist() == [-1, 0, -1, 0, 0]
    assert [t.tree_id for t in fewer.trees] == [2] and fewer.skipped_tree_ids == (1,)


def test_bad_input_is_refused() -> None:
    pts = np.zeros((2, 3))
    ok = np.array([_row(1, 0, 0, 0.3)])
    with pytest.raises(ValueError, match="shape"):
        clusters_from_tree_map(pts, ground=np.zeros(3, bool), height_m=np.zeros(2), tree_map=ok)
    with pytest.raises(ValueError, match="positive diameters"):
        clusters_from_tree_map(
            pts, ground=np.zeros(2, bool), height_m=np.zeros(2), tree_map=[_row(1, 0, 0, 0)]
        )
    with pytest.raises(ValueError, match="tree_map must have shape"):
        clusters_from_tree_map(pts, ground=np.zeros(2, bool), height_m=np.zeros(2), tree_map=[1])
    with pytest.raises(ValueError, match="max_height_m"):
        SeedConfig(min_height_m=1.0, max_height_m=0.5)
    with pytest.raises(ValueError, match="margin_m"):
        SeedConfig(margin_m=-0.1)
    empty = clusters_from_tree_map(
        pts, ground=np.zeros(2, bool), height_m=np.ones(2), tree_map=np.zeros((0, 8))
    )
    assert empty.trees == () and empty.labels.tolist() == [-1, -1]


def _trunk(x: float, y: float, d: float) -> np.ndarray:
    ring = np.column_stack([x + d / 2 * np.cos(ANGLES), y + d / 2 * np.sin(ANGLES)])
    return np.concatenate([np.column_stack([ring, np.full(len(ring), z)]) for z in RING_Z])


def _with_map(session: Session, sequence: Sequence, data_dir: Path) -> np.ndarray:
    """Flat ground at z = 0 (0.2 m grid), the two trunks of WORLD and a bush at (3, 2)."""
    gx, gy = np.meshgrid(np.arange(0, 12.01, 0.2), np.arange(-4, 4.01, 0.2))
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    bush = np.column_stack([3 + 0.02 * np.arange(100) % 0.4, np.full(100, 2.0), np.full(100, 0.8)])
    points = np.concatenate([ground, *(_trunk(x, y, d) for x, y, d in WORLD), bush])
    ArrayStore(data_dir / sequence.storage_dir).write(MAP_POINTS_KEY, points)
    sequence.map_point_count = len(points)
    session.add(sequence)
    session.commit()
    return points


def test_service_proposes_each_mapped_tree_with_its_source(
    runtime: Runtime, session: Session
) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    seq_id = sequence.id or 0
    with pytest.raises(InvalidInput, match="has no map yet"):
        clustering_service.cluster_from_tree_map(
            session, data_dir=data_dir, sequence_id=seq_id, actor_id=None
        )
    points = _with_map(session, sequence, data_dir)
    with pytest.raises(InvalidInput, match="has no track run"):
        clustering_service.cluster_from_tree_map(
            session, data_dir=data_dir, sequence_id=seq_id, actor_id=None
        )
    assert clustering_service.list_cluster_sets(session, sequence_id=seq_id) == []
    track = tracking_service.track(
        session, data_dir=data_dir, sequence_id=seq_id, model="baseline", actor_id=None
    )
    run = clustering_service.cluster_from_tree_map(
        session, data_dir=data_dir, sequence_id=seq_id, actor_id=None
    )
    assert run.algorithm == "tree_map"
    assert run.params["source"] == f"tree map of track run {track.id}, model baseline"
    assert run.params["track_run_id"] == track.id and run.params["skipped_tree_ids"] == []
    clusters = clustering_service.list_clusters(session, cluster_set_id=run.id or 0)
    assert [c.status for c in clusters] == [ClusterStatus.proposed] * 2
    assert all(c.run_status == ClusterStatus.proposed for c in clusters)
    assert all(c.source == ClusterSource.model for c in clusters)
    # RANSAC's 0.5 m slab takes the rings below 0.5 m as ground: 25 rings of 24 points remain
    labels = ArrayStore(data_dir / sequence.storage_dir).read(clusterset_labels_key(run.id or 0))
    for c, (x, y, d) in zip(clusters, sorted(WORLD), strict=True):
        assert c.point_count == 25 * 24 == int(np.sum(labels == c.label))
        np.testing.assert_allclose(
            [c.box_cx, c.box_cy, c.box_cz, c.box_dx, c.box_dy, c.box_dz],
            [x, y, 1.75, d, d, 2.4], atol=1e-9,
        )  # fmt: skip
        np.testing.assert_allclose([c.trunk_x_m, c.trunk_y_m, c.diameter_m], [x, y, d], atol=1e-9)
        # the ground plane's refit on its slab includes the trunks' lowest rings: near 0, not 0
        assert c.base_z_m is not None and abs(c.base_z_m) < 0.05
        members = points[labels == c.label]
        assert np.all(np.hypot(members[:, 0] - x, members[:, 1] - y) <= d / 2 + 1e-9)
    assert int(np.sum(labels >= 0)) == 2 * 25 * 24  # the bush is nobody's

    bad = clustering_service.SeedParams(min_height_m=2.0, max_height_m=1.0)
    with pytest.raises(InvalidInput, match="max_height_m must be above"):
        clustering_service.cluster_from_tree_map(
            session, data_dir=data_dir, sequence_id=seq_id, params=bad, actor_id=None
        )
    with pytest.raises(NotFound, match="track run 99 not found"):
        clustering_service.cluster_from_tree_map(
            session, data_dir=data_dir, sequence_id=seq_id, track_run_id=99, actor_id=None
        )
    assert [r.id for r in clustering_service.list_cluster_sets(session, sequence_id=seq_id)] == [
        run.id
    ]


def test_cli_flag_and_job_kind(
    runtime: Runtime,
    session: Session,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    data_dir = runtime.settings.data_dir
    sequence = scripted(session, data_dir)
    seq_id = sequence.id or 0
    _with_map(session, sequence, data_dir)
    monkeypatch.setenv("ARBORIST_DATA_DIR", str(data_dir))
    get_settings.cache_clear()
    try:
        with pytest.raises(SystemExit) as refused:
            main(["cluster", "scripted", "--from-tree-map"])
        assert refused.value.code == 1
        assert "has no track run" in capsys.readouterr().err
        track = tracking_service.track(
            session, data_dir=data_dir, sequence_id=seq_id, model="baseline", actor_id=None
        )
        with pytest.raises(SystemExit) as done:
            main(["cluster", "scripted", "--from-tree-map", "--track-run", str(track.id)])
        assert done.value.code == 0
        out = capsys.readouterr().out
        assert f"from the tree map of track run {track.id}, model baseline: 2 proposed" in out
    finally:
        get_settings.cache_clear()

    job = job_service.enqueue(
        session, kind="map.seed_review", params={"sequence_id": seq_id}, actor_id=None,
        actor_role=Role.lead,
    )  # fmt: skip
    ran = Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    assert ran is not None and ran.id == job.id
    row = job_service.get_job(session, job_id=job.id or 0)
    session.refresh(row)
    assert row.status == JobStatus.succeeded, row.error
    assert row.result is not None
    assert row.result["clusters"] == 2 and row.result["track_run_id"] == track.id
    runs = clustering_service.list_cluster_sets(session, sequence_id=seq_id)
    assert [r.algorithm for r in runs] == ["tree_map", "tree_map"]
    assert runs[1].parent_id == runs[0].id and runs[1].job_id == job.id
