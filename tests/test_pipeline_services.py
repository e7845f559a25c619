"""The pipeline stages as services on a small simulated plot: cluster, review, labels, export."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import ClusterStatus, Role
from app.runtime import Runtime
from app.services import clustering, exports, labeling, mapping, review
from app.services.errors import Conflict, InvalidInput, PermissionDenied
from app.services.storage import sequence_store
from pipeline.io.formats.kitti import read_label_file, read_velodyne
from pipeline.store.layout import label_set_key
from tests.conftest import bearer
from tests.support.pipeline import clustered, simulated_sequence

SMALL = {"min_cluster_points": 300}


def _statuses(session: Session, run_id: int) -> dict[int, ClusterStatus]:
    return {c.id or 0: c.status for c in clustering.list_clusters(session, cluster_set_id=run_id)}


def test_cluster_review_labels_sparsify_export(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    assert sequence.map_point_count > 10_000
    run = clustered(runtime, session, sequence, **SMALL)
    proposed = [c for c in clustering.list_clusters(session, cluster_set_id=run.id or 0)
                if c.status == ClusterStatus.proposed]  # fmt: skip
    assert len(proposed) >= 2
    assert all(c.box_dz > 1.0 for c in proposed)
    # The run records the ground it used and its one-line summary (the job result's too).
    assert run.params["ground_used"] == "ransac"
    assert run.params["summary"].startswith(f"{len(proposed)} proposed, ")
    with pytest.raises(InvalidInput, match="no accepted clusters"):
        labeling.generate_labels(
            session, data_dir=data_dir, sequence_id=sequence.id or 0,
            params=labeling.LabelParams(), actor_id=None,
        )  # fmt: skip
    accepted = review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
    assert accepted == len(proposed)
    label_set = labeling.generate_labels(
        session, data_dir=data_dir, sequence_id=sequence.id or 0,
        params=labeling.LabelParams(), actor_id=None,
    )  # fmt: skip
    assert label_set.box_count > 0
    assert label_set.frame_count == sequence.frame_count
    # Every proposed cluster is decided, but nobody marked the review complete: made, with a warning.
    assert label_set.params["review_warning"].startswith(
        f"review of {sequence.name!r} is not marked complete (all {len(proposed)} clusters reviewed"
    )
    total = labeling.sparsify_sequence(
        session, data_dir=data_dir, sequence_id=sequence.id or 0,
        params=labeling.SparsifyParams(), actor_id=None,
    )  # fmt: skip
    assert total > 0
    out = data_dir / "exports" / "export"  # exports go inside the data directory's exports/
    strict = exports.ExportParams(name="ds1", sequences=[sequence.name], out_dir=str(out),
                                  require_review=True)  # fmt: skip
    with pytest.raises(InvalidInput, match=r"is not marked complete .*; refused because"):
        exports.export_dataset(session, data_dir=data_dir, params=strict, actor_id=None)
    assert not out.exists()
    params = exports.ExportParams(name="ds1", sequences=[sequence.name], out_dir=str(out))
    dataset = exports.export_dataset(session, data_dir=data_dir, params=params, actor_id=None)
    assert dataset.frame_count == sequence.frame_count
    assert dataset.params["review_warnings"] == [label_set.params["review_warning"]]
    velodyne = sorted((out / "training" / "velodyne").glob("*.bin"))
    assert len(velodyne) == sequence.frame_count
    assert read_velodyne(velodyne[0]).shape[1] == 4
    n_lines = sum(len(read_label_file(p)) for p in (out / "training" / "label_2").glob("*.txt"))
    manifest = json.loads((out / "manifest.json").read_text())
    assert n_lines == dataset.label_count == manifest["totals"]["labels"]
    # Every box is written, off the image (dropped) or without a point of the sparse scan (empty).
    totals = manifest["totals"]
    assert n_lines + totals["dropped_labels"] + totals["empty_labels"] == label_set.box_count
    assert totals["images"] + totals["rendered_images"] == sequence.frame_count
    with pytest.raises(Conflict, match="'ds1' already exists"):
        exports.export_dataset(session, data_dir=data_dir, params=params, actor_id=None)


def test_stale_labels_and_changed_map_are_refused(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, **SMALL)
    clusters = clustering.list_clusters(session, cluster_set_id=run.id or 0)
    review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
    labeling.generate_labels(
        session, data_dir=data_dir, sequence_id=sequence.id or 0,
        params=labeling.LabelParams(), actor_id=None,
    )  # fmt: skip
    labeling.sparsify_sequence(
        session, data_dir=data_dir, sequence_id=sequence.id or 0,
        params=labeling.SparsifyParams(), actor_id=None,
    )  # fmt: skip
    first = clusters[0]
    session.refresh(first)
    review.apply_action(
        session, cluster_id=first.id or 0, action=review.ReviewAction.delete,
        version=first.version, actor_id=None, actor_role=Role.annotator,
    )  # fmt: skip
    params = exports.ExportParams(name="ds", sequences=[sequence.name], out_dir="x")
    with pytest.raises(InvalidInput, match="reviewed after its labels"):
        exports.export_dataset(session, data_dir=data_dir, params=params, actor_id=None)
    assert not (data_dir / "exports" / "x").exists()
    mapping.fuse_sequence(
        session, data_dir=data_dir, sequence_id=sequence.id or 0,
        params=mapping.FuseParams(max_range_m=5.0), actor_id=None,
    )  # fmt: skip
    with pytest.raises(InvalidInput, match="map of 'plot' changed"):
        labeling.generate_labels(
            session, data_dir=data_dir, sequence_id=sequence.id or 0,
            params=labeling.LabelParams(), actor_id=None,
        )  # fmt: skip


def test_review_actions_versions_and_roles(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, **SMALL)
    rows = clustering.list_clusters(session, cluster_set_id=run.id or 0)
    target = next(c for c in rows if c.status == ClusterStatus.proposed)
    cid, v = target.id or 0, target.version
    with pytest.raises(PermissionDenied):
        review.apply_action(session, cluster_id=cid, action=review.ReviewAction.accept,
                            version=v, actor_id=None, actor_role=Role.viewer)  # fmt: skip
    accepted = review.apply_action(session, cluster_id=cid, action=review.ReviewAction.accept,
                                   version=v, actor_id=None, actor_role=Role.annotator)  # fmt: skip
    assert (accepted.status, accepted.version) == (ClusterStatus.accepted, v + 1)
    assert accepted.reviewed_at is not None
    with pytest.raises(Conflict) as stale:
        review.apply_action(session, cluster_id=cid, action=review.ReviewAction.delete,
                            version=v, actor_id=None, actor_role=Role.annotator)  # fmt: skip
    assert stale.value.current is not None
    assert stale.value.current["status"] == "accepted"
    assert stale.value.current["version"] == v + 1
    with pytest.raises(Conflict, match="cannot promote a cluster that is accepted"):
        review.apply_action(session, cluster_id=cid, action=review.ReviewAction.promote,
                            version=v + 1, actor_id=None, actor_role=Role.annotator)  # fmt: skip
    deleted = review.apply_action(session, cluster_id=cid, action=review.ReviewAction.delete,
                                  version=v + 1, actor_id=None, actor_role=Role.annotator)  # fmt: skip
    restored = review.apply_action(session, cluster_id=cid, action=review.ReviewAction.restore,
                                   version=deleted.version, actor_id=None,
                                   actor_role=Role.annotator)  # fmt: skip
    assert restored.status == ClusterStatus.proposed
    candidates = [c for c in rows if c.status == ClusterStatus.candidate]
    if candidates:
        c = candidates[0]
        promoted = review.apply_action(session, cluster_id=c.id or 0,
                                       action=review.ReviewAction.promote, version=c.version,
                                       actor_id=None, actor_role=Role.annotator)  # fmt: skip
        assert promoted.status == ClusterStatus.accepted
        back = review.apply_action(session, cluster_id=c.id or 0,
                                   action=review.ReviewAction.restore, version=promoted.version,
                                   actor_id=None, actor_role=Role.annotator)  # fmt: skip
        assert back.status == ClusterStatus.candidate
    # Restore goes back to what the run made of the cluster, whatever its size (a big trunkless
    # cluster is a candidate); without a recorded run status, by point count.
    assert all(c.run_status == c.status for c in rows)  # after review round trips
    big = next(c for c in rows if c.id != cid and c.status == ClusterStatus.proposed)
    for run_status, points, expected in (
        (ClusterStatus.candidate, SMALL["min_cluster_points"] * 10, ClusterStatus.candidate),
        (None, SMALL["min_cluster_points"] - 1, ClusterStatus.candidate),
        (None, SMALL["min_cluster_points"], ClusterStatus.proposed),
    ):
        session.refresh(big)
        big.run_status, big.point_count = run_status, points
        session.add(big)
        session.commit()
        done = review.apply_action(session, cluster_id=big.id or 0,
                                   action=review.ReviewAction.delete, version=big.version,
                                   actor_id=None, actor_role=Role.annotator)  # fmt: skip
        back = review.apply_action(session, cluster_id=big.id or 0,
                                   action=review.ReviewAction.restore, version=done.version,
                                   actor_id=None, actor_role=Role.annotator)  # fmt: skip
        assert back.status == expected, (run_status, points)


def test_boxes_stand_on_the_runs_ground_also_without_a_stored_base(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, **SMALL)
    review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
    store = sequence_store(data_dir, sequence)

    def bottoms() -> dict[tuple[int, int], float]:
        label_set = labeling.generate_labels(
            session, data_dir=data_dir, sequence_id=sequence.id or 0,
            params=labeling.LabelParams(), actor_id=None,
        )  # fmt: skip
        boxes = np.asarray(store.read(label_set_key(label_set.id or 0)))
        return {(int(r[0]), int(r[1])): float(r[4] - r[7] / 2) for r in boxes}

    before = bottoms()
    assert before
    # A cluster without a stored base (as a re-created drawing has): its ground is rebuilt from
    # the run's ground points; the plane refitted to them is the run's plane.
    cluster = next(c for c in clustering.list_clusters(session, cluster_set_id=run.id or 0)
                   if c.status == ClusterStatus.accepted)  # fmt: skip
    base = cluster.base_z_m
    assert base is not None
    cluster.base_z_m = None
    session.add(cluster)
    session.commit()
    after = bottoms()
    assert after.keys() == before.keys()
    mine = [k for k in before if k[1] == cluster.id]
    assert mine
    for k in before:
        assert after[k] == pytest.approx(before[k], abs=0.02 if k in mine else 0.0), k


def test_reclustering_carries_review_over(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    first = clustered(runtime, session, sequence, **SMALL)
    rows = [c for c in clustering.list_clusters(session, cluster_set_id=first.id or 0)
            if c.status == ClusterStatus.proposed]  # fmt: skip
    keep, drop = rows[0], rows[1]
    for row, action in ((keep, review.ReviewAction.accept), (drop, review.ReviewAction.delete)):
        review.apply_action(session, cluster_id=row.id or 0, action=action, version=row.version,
                            actor_id=None, actor_role=Role.annotator)  # fmt: skip
    before = _statuses(session, first.id or 0)
    second = clustered(runtime, session, sequence, **SMALL, ground="terrain")
    assert second.parent_id == first.id
    assert _statuses(session, first.id or 0) == before  # the old run is untouched
    new = clustering.list_clusters(session, cluster_set_id=second.id or 0)
    carried = {c.carried_from_id: c.status for c in new if c.carried_from_id is not None}
    assert carried == {keep.id: ClusterStatus.accepted, drop.id: ClusterStatus.deleted}


def test_cluster_api(client: TestClient, users: dict[Role, object], tmp_path: Path) -> None:
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    from app.db.engine import session_scope

    with session_scope(runtime.engine) as session:
        sequence, _ = simulated_sequence(runtime, session, tmp_path)
        run = clustered(runtime, session, sequence, **SMALL)
    annotator, viewer = bearer(client, "annotator"), bearer(client, "viewer")
    client.cookies.clear()
    listing = client.get(f"/api/sequences/{sequence.id}/clusters", headers=viewer).json()
    assert listing["count"] == run.cluster_count
    first = next(c for c in listing["data"] if c["status"] == "proposed")
    assert set(first["box"]) == {"cx", "cy", "cz", "dx", "dy", "dz", "yaw"}
    url = f"/api/clusters/{first['id']}/actions"
    denied = client.post(url, json={"action": "accept", "version": first["version"]},
                         headers=viewer)  # fmt: skip
    assert denied.status_code == 403
    ok = client.post(url, json={"action": "accept", "version": first["version"]},
                     headers=annotator)  # fmt: skip
    assert ok.status_code == 200
    assert ok.json()["status"] == "accepted"
    stale = client.post(url, json={"action": "delete", "version": first["version"]},
                        headers=annotator)  # fmt: skip
    assert stale.status_code == 409
    assert stale.json()["current"]["version"] == first["version"] + 1
    bad = client.post(url, json={"action": "explode", "version": 1}, headers=annotator)
    assert bad.status_code == 422
    runs = client.get(f"/api/sequences/{sequence.id}/cluster-sets", headers=viewer).json()
    assert [r["id"] for r in runs["data"]] == [run.id]
    assert np.isfinite(first["box"]["cx"])


def test_single_frame_baseline(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    from app.services import detection
    from pipeline.detectors.base import DETECTION_COLUMNS
    from pipeline.store.arraystore import ArrayStore

    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    count = detection.run_baseline(
        session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
        params=detection.BaselineParams(min_cluster_points=300), actor_id=None,
    )  # fmt: skip
    run = detection.latest_detection_run(
        session, sequence_id=sequence.id or 0, detector=detection.BASELINE
    )
    assert run is not None and run.detection_count == count and run.kind == "baseline"
    assert run.frames == list(range(sequence.frame_count))
    stored = ArrayStore(runtime.settings.data_dir / sequence.storage_dir).read(run.array_key)
    assert stored.shape == (count, len(DETECTION_COLUMNS))
    assert count > 0
    assert set(np.unique(stored[:, 0])) <= set(range(sequence.frame_count))
    assert np.all(stored[:, 6] >= 300)  # the score is the cluster's point count


def test_provided_map_obj_is_used(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    import open3d as o3d

    sequence, source = simulated_sequence(runtime, session, tmp_path)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(0, 5, (500, 3)))
    o3d.io.write_point_cloud(str(tmp_path / "map.ply"), cloud)
    (tmp_path / "map.ply").rename(source / "map.obj")  # the paper's code: PLY named .obj
    fused = mapping.fuse_sequence(
        session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
        params=mapping.FuseParams(use_provided_map=True), actor_id=None,
    )  # fmt: skip
    assert fused.map_point_count == 500
    assert fused.map_params["source"] == "provided"
    (source / "map.obj").unlink()
    with pytest.raises(InvalidInput, match=r"no provided map \(map\.ply or map\.obj\)"):
        mapping.fuse_sequence(
            session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
            params=mapping.FuseParams(use_provided_map=True), actor_id=None,
        )  # fmt: skip
