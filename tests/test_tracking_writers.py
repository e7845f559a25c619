"""Files of a tracking run: tree map CSV / GeoJSON / PLY and KITTI tracking lines."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.geometry.boxes import Box3D, from_kitti
from pipeline.io.formats.kitti import calib_from_intrinsics, parse_label_line
from pipeline.tracking import (
    FieldOfView,
    TrackerConfig,
    TreeMap,
    track_sequence,
    write_kitti_tracking,
    write_tree_map_csv,
    write_tree_map_geojson,
    write_tree_map_ply,
)

HEADER = "id,x,y,diameter_m,diameter_sd_m,observations,first_frame,last_frame"


def _tree_map() -> TreeMap:
    return TreeMap(
        ids=np.array([3, 8]),
        x_m=np.array([1.25, -2.5]),
        y_m=np.array([0.5, 7.125]),
        diameter_m=np.array([0.3, 0.45]),
        diameter_sd_m=np.array([0.01, 0.02]),
        observations=np.array([12, 4]),
        first_frame=np.array([0, 5]),
        last_frame=np.array([40, 9]),
        z_bottom_m=np.array([0.1, -0.2]),
        height_m=np.array([4.0, 6.5]),
    )


def _result():  # type: ignore[no-untyped-def]
    dets = {
        k: np.array([[5.0, 0.5, -1.3, 0.3, 4.0, 0.8], [8.0, -1.0, -1.2, 0.4, 5.0, 0.6]])
        for k in range(4)
    }
    dets[4] = dets[0][:1]
    poses = np.repeat(np.eye(4)[None], 5, axis=0)
    return track_sequence(dets, poses, TrackerConfig(min_hits=2), fov=FieldOfView(90.0, 20.0))


def test_csv_header_and_round_trip(tmp_path: Path) -> None:
    path = write_tree_map_csv(tmp_path / "out" / "tree_map.csv", _tree_map())
    text = path.read_text()
    assert text.splitlines()[0] == HEADER
    rows = list(csv.DictReader(text.splitlines()))
    assert [int(r["id"]) for r in rows] == [3, 8]
    assert [float(r["y"]) for r in rows] == [0.5, 7.125]
    assert [int(r["observations"]) for r in rows] == [12, 4]
    assert rows[1] == {
        "id": "8", "x": "-2.500000", "y": "7.125000", "diameter_m": "0.450000",
        "diameter_sd_m": "0.020000", "observations": "4", "first_frame": "5", "last_frame": "9",
    }  # fmt: skip
    empty = write_tree_map_csv(tmp_path / "empty.csv", TreeMap.empty())
    assert empty.read_text() == HEADER + "\n"


def test_geojson_points_and_crs_only_when_given(tmp_path: Path) -> None:
    doc = json.loads(write_tree_map_geojson(tmp_path / "a.geojson", _tree_map()).read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    first = doc["features"][0]
    assert first["geometry"] == {"type": "Point", "coordinates": [1.25, 0.5]}
    assert first["properties"] == {
        "id": 3, "diameter_m": 0.3, "diameter_sd_m": 0.01, "observations": 12,
        "first_frame": 0, "last_frame": 40,
    }  # fmt: skip
    crs = "urn:ogc:def:crs:EPSG::32633"
    doc = json.loads(write_tree_map_geojson(tmp_path / "b.geojson", _tree_map(), crs).read_text())
    assert doc["crs"] == {"type": "name", "properties": {"name": crs}}
    with pytest.raises(ValueError, match="crs"):
        write_tree_map_geojson(tmp_path / "c.geojson", _tree_map(), crs=" ")


def test_ply_header_and_vertices(tmp_path: Path) -> None:
    lines = write_tree_map_ply(tmp_path / "m.ply", _tree_map()).read_text().splitlines()
    end = lines.index("end_header")
    assert lines[0] == "ply" and lines[1] == "format ascii 1.0"
    assert "element vertex 2" in lines
    props = [line.split()[-1] for line in lines[:end] if line.startswith("property")]
    assert props == ["x", "y", "z", "diameter_m", "diameter_sd_m", "height_m", "id",
                     "observations"]  # fmt: skip
    values = np.array([[float(v) for v in line.split()] for line in lines[end + 1 :]])
    np.testing.assert_allclose(values[:, :3], [[1.25, 0.5, 0.1], [-2.5, 7.125, -0.2]])
    assert values[:, 6].tolist() == [3, 8]


def test_kitti_tracking_lines_without_intrinsics(tmp_path: Path) -> None:
    result = _result()
    files = write_kitti_tracking(tmp_path / "tracks", result)
    assert [f.name for f in files] == [f"{k:06d}.txt" for k in range(5)]
    assert files[0].read_text() == ""  # nothing confirmed yet (min_hits 2)
    lines = files[1].read_text().splitlines()
    assert len(lines) == 2
    frame, track, rest = lines[0].split(" ", 2)
    assert (frame, track) == ("1", "0")
    label = parse_label_line(rest)
    assert label.type == "Tree" and label.occluded == 3 and label.truncated == -1.0
    assert label.bbox == (-1.0, -1.0, -1.0, -1.0)
    assert label.score == pytest.approx(0.8)
    # the 3-D box is the upright trunk: l = w = diameter, h = height, bottom at z = -1.3
    box = from_kitti(label.kitti_box)
    want = Box3D(5.0, 0.5, -1.3 + 2.0, 0.3, 0.3, 4.0, -math.pi / 2)
    np.testing.assert_allclose(box.as_array(), want.as_array(), atol=0.006)
    # frame 4: track 1 coasts (no detection) but is still written
    assert [line.split()[1] for line in files[4].read_text().splitlines()] == ["0", "1"]


def test_kitti_tracking_lines_with_intrinsics(tmp_path: Path) -> None:
    calib = calib_from_intrinsics(528.0, 528.0, 640.0, 360.0, 0.12)
    files = write_kitti_tracking(tmp_path / "t", _result(), calib=calib, image_wh=(1280, 720))
    label = parse_label_line(files[2].read_text().splitlines()[0].split(" ", 2)[2])
    x1, y1, x2, y2 = label.bbox
    # the trunk 5 m ahead, 0.5 m left: centred at u = 640 - 528 * 0.5 / 5 (about 587 px)
    assert x1 < 587 < x2 and 0 <= y1 < y2 <= 719
    assert 0.0 <= label.truncated <= 1.0
    with pytest.raises(ValueError, match="both calib and image_wh"):
        write_kitti_tracking(tmp_path / "u", _result(), calib=calib)


def test_tree_map_validates_its_arrays() -> None:
    tm = _tree_map()
    with pytest.raises(ValueError, match="unique"):
        TreeMap(np.array([1, 1]), *(getattr(tm, f) for f in list(tm.__dataclass_fields__)[1:]))
    with pytest.raises(ValueError, match="shape"):
        TreeMap(np.array([1]), *(getattr(tm, f) for f in list(tm.__dataclass_fields__)[1:]))
    np.testing.assert_allclose(tm.as_array()[1], [8, -2.5, 7.125, 0.45, 0.02, 4, 5, 9])
