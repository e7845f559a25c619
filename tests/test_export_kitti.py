"""KITTI-style export: files, labels, split by sequence, determinism and atomicity."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.executor import ProcessPoolExecutor
from pipeline.export import ExportConfig, ExportSequence, export_kitti, read_manifest
from pipeline.export.render import DEPTH_RANGE_M, render_depth_image, render_depth_png
from pipeline.geometry.boxes import Box3D, from_kitti
from pipeline.io.formats.kitti import (
    calib_from_intrinsics,
    read_calib_file,
    read_label_file,
    read_velodyne,
)
from pipeline.io.sequence.records import Calibration
from pipeline.labels import FrameLabel
from pipeline.sparsify import SparsifyConfig
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import frame_key

CALIB = Calibration(
    fx_px=500.0, fy_px=500.0, cx_px=320.0, cy_px=240.0,
    image_width_px=640, image_height_px=480, baseline_m=0.12,
)  # fmt: skip
OFF_IMAGE = Box3D(5.0, 50.0, 1.0, 0.3, 0.3, 4.0)  # far to the left: misses the image
EMPTY = Box3D(12.0, 6.0, 1.0, 0.3, 0.3, 2.0)  # in the image, but no point of the scan inside


def sparse_frame(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform([1, -5, -1, 0], [15, 5, 3, 1], (40 + seed, 4))
    return pts.astype(np.float32)


def label_boxes(k: int) -> list[Box3D]:
    """The two trees of the k-th frame of a sequence (each holds a point of its scan)."""
    return [Box3D(4.0 + j + k, 1.0 - j, 1.5, 0.35, 0.4, 3.1) for j in range(2)]


def scan(i: int, k: int) -> np.ndarray:
    """Sparse frame ``i`` (the k-th of its sequence): random points (none with y > 5, so none in
    EMPTY) and one point at the centre of each of its trees."""
    centres = [[b.x, b.y, b.z, 0.5] for b in label_boxes(k)]
    return np.vstack([sparse_frame(i), np.array(centres, dtype=np.float32)])


def make_sequence(
    root: Path, name: str, indices: list[int], *, images: bool = False
) -> ExportSequence:
    store = ArrayStore(root / name)
    labels = []
    for k, i in enumerate(indices):
        store.write_frame(i, scan(i, k), kind="sparse")
        boxes = [FrameLabel(10 + j, box, 5 + j) for j, box in enumerate(label_boxes(k))]
        if k == 0:
            boxes.append(FrameLabel(99, OFF_IMAGE, 3))
        if k == 1:
            boxes.append(FrameLabel(98, EMPTY, 4))  # seen in the dense frame, not in the scan
        labels.append(tuple(boxes))
    paths: tuple[Path | None, ...] | None = None
    if images:
        paths = tuple(
            _png(root / f"{name}_{i}.png", i) if k % 2 == 0 else None for k, i in enumerate(indices)
        )
    return ExportSequence(name, store.root, CALIB, tuple(indices), tuple(labels), paths)


def _png(path: Path, seed: int, size: tuple[int, int] = (640, 480)) -> Path:
    """A real PNG of ``size`` (width, height) px: the calibration's by default."""
    image = np.random.default_rng(seed).integers(0, 256, (size[1], size[0], 3), np.uint8)
    ok, data = cv2.imencode(".png", image)
    assert ok
    path.write_bytes(data.tobytes())
    return path


@pytest.fixture
def two(tmp_path: Path) -> list[ExportSequence]:
    """walk_a: frames 0, 1, 2 (images on 0 and 2); walk_b: frames 5, 7 (no images)."""
    return [
        make_sequence(tmp_path / "stores", "walk_a", [0, 1, 2], images=True),
        make_sequence(tmp_path / "stores", "walk_b", [5, 7]),
    ]


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def leftovers(root: Path) -> list[str]:
    """Temporary export directories anywhere below ``root``."""
    return sorted(p.name for p in root.rglob("*") if ".tmp-" in p.name)


def test_export_writes_frames_labels_calib_images_and_manifest(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    out = tmp_path / "exports" / "set1"
    progress: list[tuple[int, int]] = []
    manifest = export_kitti(
        two,
        out,
        ExportConfig(software_version="0.1.0"),
        on_progress=lambda d, t: progress.append((d, t)),
    )
    assert progress[-1] == (5, 5)
    training = out / "training"
    ids = [f"{i:06d}" for i in range(5)]
    assert sorted(p.stem for p in (training / "velodyne").iterdir()) == ids
    assert sorted(p.stem for p in (training / "label_2").iterdir()) == ids
    assert sorted(p.stem for p in (training / "calib").iterdir()) == ids
    # image_2 for every frame: walk_a's images of frames 0 and 2 copied, the others rendered.
    assert sorted(p.stem for p in (training / "image_2").iterdir()) == ids
    source = two[0].image_paths[2] if two[0].image_paths else None
    assert source is not None
    assert (training / "image_2" / "000002.png").read_bytes() == source.read_bytes()
    # Velodyne = the sparse frames, in order; walk_b's frames 5 and 7 are ids 3 and 4.
    for out_id, (seq, i) in enumerate([(0, 0), (0, 1), (0, 2), (1, 5), (1, 7)]):
        k = two[seq].frame_indices.index(i)
        np.testing.assert_array_equal(
            read_velodyne(training / "velodyne" / f"{out_id:06d}.bin"), scan(i, k)
        )
        assert read_calib_file(training / "calib" / f"{out_id:06d}.txt") == calib_from_intrinsics(
            500, 500, 320, 240, 0.12
        )
        written = read_label_file(training / "label_2" / f"{out_id:06d}.txt")
        expected = [f for f in two[seq].labels[k] if f.box not in (OFF_IMAGE, EMPTY)]
        assert len(written) == len(expected) == 2
        for label, frame_label in zip(written, expected, strict=True):
            assert label.type == "Tree"
            # Manifest v2: ry = 0 (an upright trunk has no heading), so l is the box's y extent
            # and w its x extent; the box itself is the same (its corners, to the 0.01 m print).
            box = frame_label.box
            assert label.ry == 0.0
            assert (label.l, label.w, label.h) == pytest.approx((box.dy, box.dx, box.dz), abs=0.01)
            np.testing.assert_allclose(
                np.sort(from_kitti(label.kitti_box).corners(), axis=0),
                np.sort(box.corners(), axis=0),
                atol=0.01,
            )
    # Manifest: counts per sequence, dropped boxes, split, id ranges.
    assert manifest.path == out.absolute()
    assert [(s.name, s.split, s.first_id, s.last_id) for s in manifest.sequences] == [
        ("walk_a", "train", 0, 2), ("walk_b", "val", 3, 4),
    ]  # fmt: skip
    summaries = [
        (s.n_frames, s.n_labels, s.n_dropped, s.n_empty, s.n_images, s.n_rendered)
        for s in manifest.sequences
    ]
    assert summaries == [(3, 6, 1, 1, 2, 1), (2, 4, 1, 1, 0, 2)]
    data = json.loads((out / "manifest.json").read_text())
    totals = {"frames": 5, "labels": 10, "dropped_labels": 2, "empty_labels": 2, "images": 2,
              "rendered_images": 3}  # fmt: skip
    assert data["totals"] == {**totals, "train_frames": 3, "val_frames": 2}
    assert data["software_version"] == "0.1.0"
    assert data["manifest_version"] == 3
    assert [s["sparsify"] for s in data["sequences"]] == [None, None]  # not recorded
    assert data["conventions"]["heading"].startswith("ry = 0 on every box")
    assert data["sequences"][1]["source_frames"] == [5, 7]
    assert read_manifest(out) == manifest
    assert (out / "ImageSets" / "train.txt").read_text() == "000000\n000001\n000002\n"
    assert (out / "ImageSets" / "val.txt").read_text() == "000003\n000004\n"
    assert leftovers(tmp_path) == []


def split_of(out: Path) -> tuple[list[str], list[str]]:
    sets = out / "ImageSets"
    return (sets / "train.txt").read_text().split(), (sets / "val.txt").read_text().split()


def test_split_puts_whole_sequences_into_val(tmp_path: Path, two: list[ExportSequence]) -> None:
    export_kitti(two, tmp_path / "a", ExportConfig(val_sequences=("walk_a",)))
    assert split_of(tmp_path / "a") == (["000003", "000004"], ["000000", "000001", "000002"])
    # Default: the last ceil(0.2 * 2) = 1 sequence in name order, whatever the export order.
    export_kitti(two[::-1], tmp_path / "b")
    assert split_of(tmp_path / "b") == (["000002", "000003", "000004"], ["000000", "000001"])
    export_kitti(two, tmp_path / "c", ExportConfig(split="all_train"))
    assert split_of(tmp_path / "c") == ([f"{i:06d}" for i in range(5)], [])
    export_kitti(two[:1], tmp_path / "d")  # one sequence only: all train
    assert split_of(tmp_path / "d") == (["000000", "000001", "000002"], [])
    with pytest.raises(ValueError, match="not among"):
        export_kitti(two, tmp_path / "e", ExportConfig(val_sequences=("nope",)))
    with pytest.raises(ValueError, match="by_sequence"):
        ExportConfig(split="all_train", val_sequences=("walk_a",))
    with pytest.raises(ValueError, match="val_fraction"):
        ExportConfig(val_fraction=1.0)
    assert not (tmp_path / "e").exists()


def test_same_inputs_give_byte_identical_trees(tmp_path: Path, two: list[ExportSequence]) -> None:
    export_kitti(two, tmp_path / "serial")
    with ProcessPoolExecutor(2) as pool:
        export_kitti(two, tmp_path / "pool", executor=pool)
    serial, pool_tree = tree(tmp_path / "serial"), tree(tmp_path / "pool")
    # velodyne, label_2, calib, image_2; ImageSets train, val and (empty) test; manifest
    assert len(serial) == 5 * 4 + 4
    assert serial["ImageSets/test.txt"] == b""
    assert serial == pool_tree


def test_refuses_a_non_empty_out_dir(tmp_path: Path, two: list[ExportSequence]) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not empty"):
        export_kitti(two, out)
    assert tree(out) == {"keep.txt": b"mine"}
    assert leftovers(tmp_path) == []
    (out / "keep.txt").unlink()  # an empty directory is fine
    assert export_kitti(two, out).path == out.absolute()


def test_missing_sparse_frame_names_it_and_leaves_nothing(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    ArrayStore(two[1].store_root).delete(frame_key("sparse", 7, "points"))
    out = tmp_path / "exports" / "broken"
    with pytest.raises(ValueError, match=r"'walk_b' frame 7.*sparsify"):
        export_kitti(two, out)
    assert not out.exists()
    assert leftovers(tmp_path) == []


def test_unreadable_sparse_frame_mid_export_cleans_up(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    path = ArrayStore(two[1].store_root).path(frame_key("sparse", 5, "points"))
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF  # same size, wrong checksum
    path.write_bytes(bytes(data))
    out = tmp_path / "exports" / "corrupt"
    with pytest.raises(ValueError, match=r"'walk_b' frame 5.*checksum"):
        export_kitti(two, out)
    assert not out.exists()
    assert leftovers(tmp_path) == []


def test_sequence_validation(tmp_path: Path, two: list[ExportSequence]) -> None:
    seq = two[1]
    with pytest.raises(ValueError, match="label tuples"):
        ExportSequence("x", seq.store_root, CALIB, (5, 7), ((),))
    with pytest.raises(ValueError, match="distinct"):
        ExportSequence("x", seq.store_root, CALIB, (5, 5), ((), ()))
    with pytest.raises(ValueError, match="PNG"):
        ExportSequence("x", seq.store_root, CALIB, (5,), ((),), (tmp_path / "a.jpg",))
    with pytest.raises(ValueError, match="distinct"):
        export_kitti([seq, seq], tmp_path / "dup")
    with pytest.raises(ValueError, match="does not exist"):
        export_kitti(
            [ExportSequence("x", seq.store_root, CALIB, (5,), ((),), (tmp_path / "a.png",))],
            tmp_path / "o",
        )


def test_every_label_holds_a_point_of_its_scan(tmp_path: Path, two: list[ExportSequence]) -> None:
    out = tmp_path / "set"
    export_kitti(two, out)
    training = out / "training"
    n_labels = 0
    for path in sorted((training / "label_2").iterdir()):
        points = read_velodyne(training / "velodyne" / f"{path.stem}.bin")[:, :3]
        for label in read_label_file(path):
            assert np.any(from_kitti(label.kitti_box).contains(points)), (path.name, label)
            n_labels += 1
    assert n_labels == 10


def test_image_2_has_the_calibrated_size_and_shows_the_scan(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    out = tmp_path / "set"
    export_kitti(two, out)
    training = out / "training"
    for path in sorted((training / "image_2").iterdir()):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert image.shape == (CALIB.image_height_px, CALIB.image_width_px, 3), path.name
        calib = read_calib_file(training / "calib" / f"{path.stem}.txt")
        assert calib.P2[0, 2] == CALIB.cx_px and calib.P2[1, 2] == CALIB.cy_px
    # A rendered frame (id 1: walk_a's frame 1 has no image): exactly the pixels its points
    # project to through P2 are coloured.
    image = cv2.imread(str(training / "image_2" / "000001.png"))
    points = read_velodyne(training / "velodyne" / "000001.bin").astype(np.float64)
    calib = read_calib_file(training / "calib" / "000001.txt")
    rect = calib.velo_to_rect(points[:, :3])
    uvw = np.hstack([rect, np.ones((len(rect), 1))]) @ calib.P2.T
    uv = np.rint(uvw[:, :2] / uvw[:, 2:3]).astype(int)
    keep = (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    expected = np.zeros((480, 640), dtype=bool)
    expected[uv[keep, 1], uv[keep, 0]] = True
    np.testing.assert_array_equal(image.any(axis=2), expected)


def test_image_of_the_wrong_size_is_refused(tmp_path: Path, two: list[ExportSequence]) -> None:
    seq = two[1]
    small = _png(tmp_path / "small.png", 0, size=(320, 240))
    bad = ExportSequence("x", seq.store_root, CALIB, (5,), ((),), (small,))
    with pytest.raises(ValueError, match=r"320 x 240 px, the calibration's image is 640 x 480"):
        export_kitti([bad], tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_render_depth_toy() -> None:
    # Two points on the optical axis (the nearer wins pixel (cx, cy)), one 1 m left at 10 m
    # (u = 320 - 500 * 1 / 10 = 270), one behind the camera and one NaN (not drawn).
    points = np.array([[10, 0, 0], [2, 0, 0], [10, 1, 0], [-3, 0, 0], [np.nan, 0, 0]])
    image = render_depth_image(points, CALIB)
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    assert sorted(zip(*np.nonzero(image.any(axis=2)), strict=True)) == [(240, 270), (240, 320)]
    turbo = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)
    near = round(255 * (1 - 2 / DEPTH_RANGE_M))
    far = round(255 * (1 - 10 / DEPTH_RANGE_M))
    np.testing.assert_array_equal(image[240, 320], turbo[near, 0, ::-1])
    np.testing.assert_array_equal(image[240, 270], turbo[far, 0, ::-1])
    png = render_depth_png(points, CALIB)
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(decoded, image)


def test_manifest_records_each_sequence_sparsify_parameters(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    a = replace(two[0], sparsify=SparsifyConfig(n_lines=64, max_range_m=15.0))
    b = replace(two[1], sparsify=SparsifyConfig())
    manifest = export_kitti([a, b], tmp_path / "out")
    data = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert data["sequences"][0]["sparsify"] == {
        "n_lines": 64, "min_elevation_deg": -35.0, "max_elevation_deg": 35.0,
        "azimuth_fov_deg": None, "n_azimuth_bins": 512, "max_range_m": 15.0,
    }  # fmt: skip
    assert data["sequences"][1]["sparsify"]["n_lines"] == 128
    back = read_manifest(tmp_path / "out")
    assert back == manifest
    assert [s.sparsify for s in back.sequences] == [a.sparsify, b.sparsify]
    # Deterministic: the same inputs give the same bytes.
    export_kitti([a, b], tmp_path / "again")
    assert tree(tmp_path / "out") == tree(tmp_path / "again")
    with pytest.raises(ValueError, match="sparsify must be a SparsifyConfig"):
        replace(two[0], sparsify={"n_lines": 64})  # type: ignore[arg-type]


def test_version_2_manifests_stay_readable_without_sparsify(
    tmp_path: Path, two: list[ExportSequence]
) -> None:
    export_kitti(two, tmp_path / "out")
    path = tmp_path / "out" / "manifest.json"
    data = json.loads(path.read_text())
    data["manifest_version"] = 2  # what the product wrote before version 3
    for entry in data["sequences"]:
        del entry["sparsify"]
    path.write_text(json.dumps(data))
    assert [s.sparsify for s in read_manifest(tmp_path / "out").sequences] == [None, None]
    data["manifest_version"] = 3  # version 3 must carry the entry
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"not a readable export manifest.*sparsify"):
        read_manifest(tmp_path / "out")
    data["manifest_version"] = 1
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="unsupported manifest_version 1"):
        read_manifest(tmp_path / "out")
    data["manifest_version"] = 3
    for entry in data["sequences"]:
        entry["sparsify"] = {"n_lines": 0}
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="sequence 'walk_a': invalid sparsify parameters"):
        read_manifest(tmp_path / "out")
