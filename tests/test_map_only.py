"""Map-only recordings: a LAS/LAZ/PLY/PCD cloud is a sequence of its own (issue 11 item 6).

Ingested (copied into the store), ground-removed, clustered, reviewed and exported as a tree map;
commands that need camera frames say so; a recording's map.ply is copied at ingest for
``fuse --provided``, and the fuse error of such a recording points at ``--provided``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.jobs.worker import Worker
from app.models import ClusterStatus, Role, User
from app.runtime import Runtime
from app.services import (
    clustering,
    detection,
    exports,
    ingest,
    labeling,
    mapping,
    review,
    reviewed_trees,
    sequences,
)
from app.services.errors import InvalidInput
from app.services.storage import sequence_store
from pipeline.ingest.open import detect_format
from pipeline.io.formats.map_cloud import PROVIDED_POINTS_KEY, read_map_cloud
from pipeline.io.sequence.folder import Frame, frame_path, write_frame
from pipeline.store.layout import MAP_POINTS_KEY
from tests.conftest import bearer
from tests.support.clouds import ORIGIN, TREES, plot_cloud, write_laz
from tests.support.folders import H, W, make_folder
from tests.test_cli import run_cli

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "forest"


def _ingest(runtime: Runtime, session: Session, path: Path, name: str = "plot") -> int:
    sequence = ingest.ingest_sequence(
        session, sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir, path=path, name=name, actor_id=None,
    )  # fmt: skip
    return sequence.id or 0


def _cluster(runtime: Runtime, session: Session, sequence_id: int, **params: object) -> int:
    run = clustering.cluster_sequence(
        session, data_dir=runtime.settings.data_dir, sequence_id=sequence_id,
        params=clustering.ClusterParams(**params),  # type: ignore[arg-type]
        actor_id=None,
    )  # fmt: skip
    return run.id or 0


def test_laz_plot_is_ingested_clustered_reviewed_and_exported_as_a_tree_map(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    laz = write_laz(tmp_path / "plot.laz", plot_cloud(ground=True))
    assert detect_format(laz) == "map"
    sequence_id = _ingest(runtime, session, laz)
    laz.unlink()  # copied into the store: never read again from where it was
    sequence = sequences.get_sequence(session, sequence_id=sequence_id)
    assert (sequence.source_format, sequence.frame_count) == ("map", 0)
    assert sequence.map_point_count == 4 * 5000 + 30_000
    # UTM-sized coordinates are stored relative to an origin (float32 keeps millimetres).
    origin = np.asarray(sequence.map_params["origin_m"])
    assert np.all(np.abs(origin - np.asarray(ORIGIN)) <= 2.0)
    stored = sequence_store(runtime.settings.data_dir, sequence).read(MAP_POINTS_KEY)
    assert stored.dtype == np.float32 and float(np.abs(stored).max()) < 20.0

    run_id = _cluster(runtime, session, sequence_id)
    run = clustering.get_cluster_set(session, cluster_set_id=run_id)
    assert run.params["ground_used"] == "ransac"
    proposed = [
        c for c in clustering.list_clusters(session, cluster_set_id=run_id)
        if c.status == ClusterStatus.proposed
    ]  # fmt: skip
    assert len(proposed) == len(TREES)
    with pytest.raises(InvalidInput, match="no accepted clusters; review it first"):
        reviewed_trees.reviewed_trees(session, sequence_id=sequence_id)
    assert review.accept_all_proposed(session, cluster_set_id=run_id, actor_id=None) == 4

    count, paths = reviewed_trees.export_tree_map(
        session, sequence_id=sequence_id, out_dir=tmp_path / "map"
    )
    assert count == 4 and [p.name for p in paths] == ["tree_map.csv", "tree_map.geojson"]
    rows = list(csv.DictReader(paths[0].open()))
    got = sorted((float(r["x"]), float(r["y"]), float(r["diameter_m"])) for r in rows)
    want = sorted((x + ORIGIN[0], y + ORIGIN[1], d) for x, y, d in TREES)
    for (gx, gy, gd), (wx, wy, wd) in zip(got, want, strict=True):
        assert abs(gx - wx) < 0.01 and abs(gy - wy) < 0.01
        assert abs(gd - wd) < 0.01
    assert all(abs(float(r["base_z_m"]) - ORIGIN[2]) < 0.1 for r in rows)  # stands on the ground
    features = json.loads(paths[1].read_text())["features"]
    assert sorted(f["geometry"]["coordinates"][0] for f in features) == sorted(g[0] for g in got)


def test_ground_free_cloud_falls_back_to_terrain_and_says_so(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    """A TLS plot cleaned of its ground, with a dense canopy: RANSAC takes the canopy; the plane
    check rejects it and the terrain model finds the trunks."""
    laz = write_laz(tmp_path / "tls.laz", plot_cloud(ground=False, canopy=True))
    sequence_id = _ingest(runtime, session, laz)
    run_id = _cluster(runtime, session, sequence_id)
    run = clustering.get_cluster_set(session, cluster_set_id=run_id)
    assert run.params["ground_used"] == "terrain"
    assert "terrain model used" in run.params["summary"]
    proposed = [
        c for c in clustering.list_clusters(session, cluster_set_id=run_id)
        if c.status == ClusterStatus.proposed
    ]  # fmt: skip
    assert len(proposed) == len(TREES)


def test_commands_that_need_frames_say_so(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    data_dir = runtime.settings.data_dir
    sequence_id = _ingest(runtime, session, write_laz(tmp_path / "p.laz", plot_cloud()))
    run_id = _cluster(runtime, session, sequence_id)
    review.accept_all_proposed(session, cluster_set_id=run_id, actor_id=None)
    with pytest.raises(InvalidInput, match="map-only recording: its map is the ingested cloud"):
        mapping.fuse_sequence(
            session, data_dir=data_dir, sequence_id=sequence_id,
            params=mapping.FuseParams(), actor_id=None,
        )  # fmt: skip
    needs = "needs camera frames, and 'plot' is a map-only recording"
    with pytest.raises(InvalidInput, match=f"^labels {needs}"):
        labeling.generate_labels(
            session, data_dir=data_dir, sequence_id=sequence_id,
            params=labeling.LabelParams(), actor_id=None,
        )  # fmt: skip
    with pytest.raises(InvalidInput, match=f"^sparsify {needs}"):
        labeling.sparsify_sequence(
            session, data_dir=data_dir, sequence_id=sequence_id,
            params=labeling.SparsifyParams(), actor_id=None,
        )  # fmt: skip
    with pytest.raises(InvalidInput, match=f"^the KITTI export {needs}"):
        exports.export_dataset(
            session, data_dir=data_dir, actor_id=None,
            params=exports.ExportParams(name="ds", sequences=["plot"], out_dir="ds"),
        )  # fmt: skip
    with pytest.raises(InvalidInput, match=f"^detect {needs}"):
        detection.run_baseline(
            session, data_dir=data_dir, sequence_id=sequence_id,
            params=detection.BaselineParams(), actor_id=None,
        )  # fmt: skip
    assert not (data_dir / "exports" / "ds").exists()


def test_folder_with_only_a_map_ply_is_a_map_only_recording(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    import open3d as o3d

    folder = tmp_path / "slam"
    folder.mkdir()
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(plot_cloud())
    o3d.io.write_point_cloud(str(folder / "map.ply"), cloud)
    assert detect_format(folder) == "map"
    sequence_id = _ingest(runtime, session, folder, name="slam")
    sequence = sequences.get_sequence(session, sequence_id=sequence_id)
    assert sequence.map_point_count == 50_000
    assert sequence.map_params["origin_m"] == [0.0, 0.0, 0.0]


def test_map_ply_of_a_recording_is_copied_and_the_fuse_error_points_at_provided(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    import open3d as o3d

    folder = make_folder(tmp_path / "rec", frames=3, with_gt=False)
    for i in range(3):  # frames without depth: fusing them gives an empty map
        write_frame(frame_path(folder, i), Frame(np.full((H, W, 3), np.nan, np.float32), None))
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(np.random.default_rng(1).uniform(0, 5, (400, 3)))
    o3d.io.write_point_cloud(str(folder / "map.ply"), cloud)
    sequence_id = _ingest(runtime, session, folder, name="rec")
    (folder / "map.ply").unlink()  # the store's copy is used
    data_dir = runtime.settings.data_dir
    with pytest.raises(InvalidInput, match=r"has 0 points; .* `arborist fuse rec --provided`"):
        mapping.fuse_sequence(
            session, data_dir=data_dir, sequence_id=sequence_id,
            params=mapping.FuseParams(), actor_id=None,
        )  # fmt: skip
    fused = mapping.fuse_sequence(
        session, data_dir=data_dir, sequence_id=sequence_id,
        params=mapping.FuseParams(use_provided_map=True), actor_id=None,
    )  # fmt: skip
    assert fused.map_point_count == 400 and fused.map_params["source"] == "provided"
    assert sequence_store(data_dir, fused).exists(PROVIDED_POINTS_KEY)


def test_broken_map_ply_is_a_warning_and_the_frames_are_kept(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    folder = make_folder(tmp_path / "rec", frames=2, with_gt=False)
    (folder / "map.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 9\nend_header\n1 2\n")
    warnings: list[str] = []
    sequence = ingest.ingest_sequence(
        session, sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir, path=folder, name="rec", actor_id=None,
        warnings=warnings,
    )  # fmt: skip
    assert sequence.frame_count == 2
    assert len(warnings) == 1 and warnings[0].startswith("provided map left out: ")
    assert "map.ply" in warnings[0]


def test_bad_map_clouds_are_refused_naming_the_file(tmp_path: Path) -> None:
    empty = tmp_path / "empty.laz"
    write_laz(empty, np.zeros((0, 3)))
    with pytest.raises(ValueError, match=r"empty\.laz: no points"):
        read_map_cloud(empty)
    two = write_laz(tmp_path / "two.laz", np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]))
    with pytest.raises(ValueError, match=r"two\.laz: 2 finite points; a map needs at least 3"):
        read_map_cloud(two)
    junk = tmp_path / "junk.las"
    junk.write_bytes(b"not a las file at all")
    with pytest.raises(ValueError, match=r"junk\.las: not a readable LAS/LAZ file"):
        read_map_cloud(junk)


def test_cli_map_only_run(tmp_path: Path) -> None:
    data = tmp_path / "data"
    laz = write_laz(tmp_path / "plot.laz", plot_cloud())
    result = run_cli(data, "ingest", str(laz), "--name", "plot")
    assert result.returncode == 0, result.stderr
    assert "0 frames, format map" in result.stdout
    assert run_cli(data, "cluster", "plot").returncode == 0
    result = run_cli(data, "labels", "plot")
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1] == (
        "error: labels needs camera frames, and 'plot' is a map-only recording without them: "
        "cluster it, review it and export its trees with `arborist treemap`"
    )
    assert run_cli(data, "review", "plot", "--accept-proposed").returncode == 0
    result = run_cli(data, "treemap", "plot", "--out", str(tmp_path / "out"))
    assert result.returncode == 0, result.stderr
    assert "wrote 4 reviewed trees of plot" in result.stdout
    assert len((tmp_path / "out" / "tree_map.csv").read_text().splitlines()) == 1 + 4


@pytest.mark.realdata
@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata is absent")
def test_real_tls_plot_as_is_and_cleaned_of_its_ground(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    """TreeLS's pine plot (terrestrial laser, 10 x 10 m, ~18 stems of 13-30 cm at breast height),
    as it is and with its ground cut away (z > 49.8 m, written with laspy) as a cleaned TLS plot."""
    import laspy

    plot = REALDATA / "pine_plot.laz"
    sequence_id = _ingest(runtime, session, plot, name="pine")
    sequence = sequences.get_sequence(session, sequence_id=sequence_id)
    assert sequence.map_point_count == 114_024
    run_id = _cluster(runtime, session, sequence_id)
    run = clustering.get_cluster_set(session, cluster_set_id=run_id)
    assert run.params["ground_used"] == "ransac"
    review.accept_all_proposed(session, cluster_set_id=run_id, actor_id=None)
    diameters = [
        t.diameter_m
        for t in reviewed_trees.reviewed_trees(session, sequence_id=sequence_id)
        if np.isfinite(t.diameter_m)
    ]
    assert len(diameters) >= 5
    assert 0.13 <= float(np.median(diameters)) <= 0.30

    las = laspy.read(str(plot))
    cleaned = laspy.LasData(las.header)
    cleaned.points = las.points[np.asarray(las.z) > 49.8]
    cleaned.write(str(tmp_path / "cleaned.laz"))
    cleaned_id = _ingest(runtime, session, tmp_path / "cleaned.laz", name="pine-cleaned")
    run = clustering.get_cluster_set(session, cluster_set_id=_cluster(runtime, session, cleaned_id))
    assert run.params["ground_used"] == "terrain"  # the RANSAC plane is not under the plot
    assert "terrain model used" in run.params["summary"]
    proposed = [
        c for c in clustering.list_clusters(session, cluster_set_id=run.id or 0)
        if c.status == ClusterStatus.proposed
    ]  # fmt: skip
    assert len(proposed) >= 4


def test_api_ingest_of_a_laz_file_with_an_inventory(
    client: TestClient, users: dict[Role, User], tmp_path: Path
) -> None:
    """The API (and the dashboard's job) ingest a map-only recording from an import folder, with
    a field inventory beside it; an inventory outside the import folders is refused up front."""
    runtime: Runtime = client.app.state.runtime  # type: ignore[attr-defined]
    lead = bearer(client, "lead")
    incoming = runtime.settings.data_dir / "incoming"
    incoming.mkdir(parents=True)
    laz = write_laz(incoming / "plot.laz", plot_cloud())
    (incoming / "trees.csv").write_text("tree,X,Y,DBH_cm\n1,500002,5000003,30\n")
    (tmp_path / "outside.csv").write_text("id,x,y,dbh\n1,1,1,0.3\n")
    body = {
        "path": str(laz),
        "name": "plot",
        "inventory": {
            "path": str(incoming / "trees.csv"),
            "columns": {"id": "tree", "x": "X", "y": "Y", "dbh": "DBH_cm"},
            "dbh_unit": "cm",
        },
    }
    outside = {**body, "inventory": {"path": str(tmp_path / "outside.csv")}}
    denied = client.post("/api/sequences/ingest", json=outside, headers=lead)
    assert denied.status_code == 403 and "outside the import folders" in denied.json()["detail"]
    job = client.post("/api/sequences/ingest", json=body, headers=lead)
    assert job.status_code == 202, job.text
    Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    done = client.get(f"/api/jobs/{job.json()['id']}", headers=lead).json()
    assert done["status"] == "succeeded", done
    assert (done["result"]["frames"], done["result"]["warnings"]) == (0, [])
    sequence = client.get("/api/sequences", headers=lead).json()["data"][0]
    assert (sequence["source_format"], sequence["map_point_count"]) == ("map", 50_000)
    trees = client.get(f"/api/sequences/{sequence['id']}/inventory", headers=lead).json()
    assert trees["trees"][0]["dbh_m"] == pytest.approx(0.30)
