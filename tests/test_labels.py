"""Per-frame labels: camera-frame boxes of map clusters, range and visibility checks."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from sqlmodel import Session, select

from app.runtime import Runtime
from pipeline.executor import ProcessPoolExecutor, SerialExecutor
from pipeline.geometry.boxes import Box3D, axis_aligned_from_points
from pipeline.geometry.transforms import apply, invert
from pipeline.labels import (
    FrameLabel,
    LabelConfig,
    cluster_boxes,
    frame_labels,
    label_sequence,
    labels_from_array,
    labels_to_array,
    prepare_clusters,
)
from pipeline.sparsify import SparsifyConfig
from pipeline.store.arraystore import ArrayStore
from pipeline.store.frames import StoredFrames


def trunk(x: float, y: float, z0: float = 0.0, height: float = 4.0) -> np.ndarray:
    """Points on a vertical cylinder (radius 0.15 m) from z0 to z0 + height, world frame."""
    angles = np.arange(16) * (2 * math.pi / 16)
    heights = np.linspace(z0, z0 + height, 17)
    a, h = np.meshgrid(angles, heights)
    return np.column_stack([x + 0.15 * np.cos(a.ravel()), y + 0.15 * np.sin(a.ravel()), h.ravel()])


def yaw_pose(yaw_deg: float, t: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    pose[:3, 3] = t
    return pose


def assert_box_close(a: Box3D, b: Box3D, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(a.as_array(), b.as_array(), atol=atol, rtol=0)


def scene() -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Cluster points per id: 1 the trunk at (5, 1), 2 an unseen tree, 3 a tree 20 m away."""
    clusters = {1: trunk(5, 1), 2: trunk(8, -2), 3: trunk(20, 0)}
    points = np.vstack(list(clusters.values()))
    labels = np.concatenate([np.full(len(v), k) for k, v in clusters.items()])
    return clusters, prepare_clusters(points, labels, [1, 2, 3])


def frame_with(seen: np.ndarray, n_nan: int = 7) -> np.ndarray:
    """A camera-frame (N, 3) float32 frame: ``seen`` points, far background and NaN rows."""
    rng = np.random.default_rng(0)
    background = np.column_stack(
        [rng.uniform(30, 40, 50), rng.uniform(-5, 5, 50), rng.uniform(0, 3, 50)]
    )
    nan = np.full((n_nan, 3), np.nan)
    return np.vstack([seen, background, nan]).astype(np.float32)


def test_trunk_in_view_gets_its_exact_box_and_point_count() -> None:
    clusters, hulls = scene()
    # The stereo surface of the half facing the camera, a little inside the map's trunk (float32
    # rounding would move points on the box's faces to either side), and two points on the faces.
    axis = np.array([5.0, 1.0, 2.0])
    surface = axis + 0.96 * (clusters[1] - axis)
    near_side = np.vstack([surface[surface[:, 0] < 5], [[4.75, 1, 2], [5.5, 1, 2], [5, 1, 0]]])
    frame = frame_with(near_side)
    out = frame_labels(hulls, np.eye(4), frame)
    assert [label.cluster_id for label in out] == [1]
    box = out[0].box
    assert_box_close(box, axis_aligned_from_points(clusters[1]))
    np.testing.assert_allclose(
        [box.x, box.y, box.z, box.dx, box.dy, box.dz], [5, 1, 2, 0.3, 0.3, 4]
    )
    assert box.yaw == 0.0
    expected = int(box.contains(frame.astype(np.float64).reshape(-1, 3)).sum())
    assert out[0].points_inside == expected == len(near_side) - 2  # 4.75 and 5.5 are outside
    # An organized (H, W, 3) frame gives the same labels.
    pad = np.full((-len(frame) % 4, 3), np.nan, np.float32)
    grid = np.vstack([frame, pad]).reshape(-1, 4, 3)
    assert frame_labels(hulls, np.eye(4), grid) == out


def test_yawed_camera_gets_the_box_in_camera_coordinates() -> None:
    clusters, hulls = scene()
    pose = yaw_pose(90.0)  # looking along world +y; world (5, 1) is 1 m ahead, 5 m to the right
    camera_world = invert(pose)
    seen = apply(camera_world, clusters[1])
    out = frame_labels(hulls, pose, frame_with(seen))
    assert [label.cluster_id for label in out] == [1]
    assert_box_close(out[0].box, axis_aligned_from_points(seen))
    np.testing.assert_allclose(out[0].box.as_array(), [1, -5, 2, 0.3, 0.3, 4, 0], atol=1e-9)
    # The camera moved: a translated, yawed pose.
    pose = yaw_pose(-30.0, (2.0, 3.0, 0.5))
    seen = apply(invert(pose), clusters[1])
    out = frame_labels(hulls, pose, frame_with(seen))
    assert_box_close(out[0].box, axis_aligned_from_points(seen))


def test_unseen_far_and_behind_trees_get_no_label() -> None:
    clusters, hulls = scene()
    far = clusters[3]  # 20 m ahead, points of the frame on it
    frame = frame_with(np.vstack([clusters[1], far]))
    assert [label.cluster_id for label in frame_labels(hulls, np.eye(4), frame)] == [1]
    wide = LabelConfig(max_range_m=25.0)
    assert [label.cluster_id for label in frame_labels(hulls, np.eye(4), frame, wide)] == [1, 3]
    # No visibility check: the unseen tree 2 is labelled too.
    blind = LabelConfig(max_range_m=25.0, min_points_inside=0)
    out = frame_labels(hulls, np.eye(4), frame, blind)
    assert [(label.cluster_id, label.points_inside) for label in out][1] == (2, 0)
    # Turned around: every tree is behind the camera, even with its points in the frame.
    back = yaw_pose(180.0)
    behind = apply(invert(back), np.vstack([clusters[1], far]))
    assert frame_labels(hulls, back, frame_with(behind), blind) == ()
    # Too few points: a stricter visibility threshold.
    few = frame_with(clusters[1][:3])
    assert frame_labels(hulls, np.eye(4), few, LabelConfig(min_points_inside=4)) == ()


def test_range_is_horizontal() -> None:
    high = trunk(14.0, 0.0, z0=4.0)  # centre (14, 0, 6): 15.2 m away in 3-D, 14 m horizontally
    hulls = prepare_clusters(high, np.zeros(len(high), dtype=np.int64), [0])
    out = frame_labels(hulls, np.eye(4), high.astype(np.float32))
    assert len(out) == 1 and math.hypot(out[0].box.x, out[0].box.z) > 15.0


def random_clusters(seed: int) -> tuple[np.ndarray, np.ndarray, list[int]]:
    rng = np.random.default_rng(seed)
    parts, labels = [], []
    sizes = [1, 2, 3, 4, 5, 40, 300, 2000]
    for cid, n in enumerate(sizes):
        centre = rng.uniform(-10, 10, 3)
        parts.append(centre + rng.normal(0, [0.5, 0.5, 2.0], (n, 3)))
        labels.append(np.full(n, cid * 3))
    flat = rng.uniform(-1, 1, (50, 3))
    flat[:, 2] = 1.5  # coplanar: Qhull cannot build a 3-D hull
    parts.append(flat)
    labels.append(np.full(50, 99))
    ids = [cid * 3 for cid in range(len(sizes))] + [99]
    return np.vstack(parts), np.concatenate(labels), ids


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hull_boxes_equal_brute_force_boxes(seed: int) -> None:
    points, labels, ids = random_clusters(seed)
    hulls = prepare_clusters(points, labels, ids)
    assert len(hulls[18]) < 2000 / 4  # the hull of a big blob is a small fraction
    for pose_seed in range(5):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.random(random_state=seed * 10 + pose_seed).as_matrix()
        pose[:3, 3] = np.random.default_rng(pose_seed).uniform(-5, 5, 3)
        boxes = cluster_boxes(hulls, pose)
        assert list(boxes) == sorted(ids)
        for cid in ids:
            brute = axis_aligned_from_points(apply(invert(pose), points[labels == cid]))
            assert_box_close(boxes[cid], brute, atol=1e-9)


def test_point_count_matches_box_contains_on_boundaries() -> None:
    rng = np.random.default_rng(3)
    cluster = rng.uniform([2, -1, 0], [4, 1, 3], (200, 3))
    hulls = prepare_clusters(cluster, np.zeros(200, dtype=np.int64), [0])
    box = cluster_boxes(hulls, np.eye(4))[0]
    # Frame points on the box's faces, corners and just outside, plus random ones.
    lo, hi = cluster.min(axis=0), cluster.max(axis=0)
    frame = np.vstack(
        [rng.uniform(lo - 0.5, hi + 0.5, (3000, 3)), lo, hi, cluster, lo - 1e-7, hi + 1e-7]
    )
    out = frame_labels(hulls, np.eye(4), frame, LabelConfig(min_points_inside=0))
    assert out[0].points_inside == int(box.contains(frame).sum())


def test_prepare_clusters_errors() -> None:
    pts = trunk(1, 1)
    labels = np.zeros(len(pts), dtype=np.int64)
    with pytest.raises(ValueError, match="cluster 5 has no finite points"):
        prepare_clusters(pts, labels, [0, 5])
    with pytest.raises(ValueError, match="distinct"):
        prepare_clusters(pts, labels, [0, 0])
    with pytest.raises(ValueError, match="labels must be integers"):
        prepare_clusters(pts, labels.astype(float), [0])
    with pytest.raises(ValueError, match="max_range_m"):
        LabelConfig(max_range_m=float("nan"))
    with pytest.raises(ValueError, match="min_points_inside"):
        LabelConfig(min_points_inside=-1)


def test_labels_array_round_trip() -> None:
    per_frame = (
        (
            FrameLabel(3, Box3D(1, 2, 3, 0.3, 0.4, 5), 17),
            FrameLabel(8, Box3D(4, -1, 2, 1, 1, 4), 1),
        ),
        (),
        (FrameLabel(3, Box3D(1.5, 2, 3, 0.3, 0.4, 5), 9),),
        (),
    )
    arr = labels_to_array(per_frame)
    assert arr.shape == (3, 10) and arr.dtype == np.float64
    assert arr[:, 0].tolist() == [0, 0, 2]
    assert labels_from_array(arr, n_frames=4) == per_frame
    assert labels_from_array(arr) == per_frame[:3]
    assert labels_to_array(()).shape == (0, 10)
    assert labels_from_array(np.zeros((0, 10))) == ()
    with pytest.raises(ValueError, match="n_frames"):
        labels_from_array(arr, n_frames=2)
    with pytest.raises(ValueError, match="shape"):
        labels_from_array(np.zeros((2, 9)))


def walk(n: int) -> np.ndarray:
    """Poses along world x with some yaw and a little pitch and roll."""
    poses = []
    for k in range(n):
        pose = np.eye(4)
        pose[:3, :3] = Rotation.from_euler("zyx", [10 * k - 20, 3 * (k % 3), -2], True).as_matrix()
        pose[:3, 3] = [k * 1.5 - 4, 0.3 * k, 1.0]
        poses.append(pose)
    return np.array(poses)


def test_label_sequence_serial_and_pool_agree(tmp_path: Path) -> None:
    clusters, hulls = scene()
    everything = np.vstack(list(clusters.values()))
    poses = walk(6)
    store = ArrayStore(tmp_path / "seq")
    for k, pose in enumerate(poses):
        seen = apply(invert(pose), everything[(everything[:, 2] > 1) | (everything[:, 1] > 0)])
        store.write_frame(k, frame_with(seen))
    loader = StoredFrames(str(store.root)).points
    progress: list[tuple[int, int]] = []
    serial = label_sequence(
        hulls,
        poses,
        loader,
        executor=SerialExecutor(),
        on_progress=lambda d, t: progress.append((d, t)),
    )
    assert progress[-1] == (6, 6)
    assert sum(len(f) for f in serial) > 0
    for k, pose in enumerate(poses):  # the range pre-filter changes nothing
        assert serial[k] == frame_labels(hulls, pose, loader(k))
    with ProcessPoolExecutor(2) as pool:
        parallel = label_sequence(hulls, poses, loader, executor=pool)
    assert parallel == serial
    with pytest.raises(ValueError, match="poses"):
        label_sequence(hulls, poses[0], loader)


def refuse_to_load(index: int) -> np.ndarray:
    raise AssertionError(f"frame {index} loaded although no tree is within range")


def test_frames_with_no_tree_in_range_are_not_loaded() -> None:
    _, hulls = scene()
    far_away = np.array([yaw_pose(0.0, (-60.0, 0.0, 0.0)), yaw_pose(45.0, (0.0, 80.0, 0.0))])
    assert label_sequence(hulls, far_away, refuse_to_load) == ((), ())
    # Just beyond the pre-filter's reach the frame is loaded and the exact test decides.
    edge = np.array([yaw_pose(0.0, (-11.0, 0.0, 0.0))])  # tree 1 centre 16.03 m away
    loaded: list[int] = []

    def load(k: int) -> np.ndarray:
        loaded.append(k)
        return trunk(5, 1) - [-11.0, 0.0, 0.0]

    assert label_sequence(hulls, edge, load) == ((),)
    assert loaded == [0]


# --- organized frames with intrinsics: the projected-window count ----------------------------

FX, FY, CX, CY = 52.0, 48.0, 41.5, 22.0
INTRINSICS = {"fx_px": FX, "fy_px": FY, "cx_px": CX, "cy_px": CY}


def back_projected(
    seed: int, height: int = 45, width: int = 80, *, dtype: type = np.float32, noise: float = 0.0
) -> np.ndarray:
    """An organized frame: random depths (NaN holes) on the rays of the pixels (``u = cx - fx *
    y / x``), optionally pushed off them by ``noise`` metres."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 12.0, (height, width))
    depth[rng.random((height, width)) < 0.25] = np.nan
    u, v = np.arange(width)[None, :], np.arange(height)[:, None]
    pts = np.stack([depth, depth * (CX - u) / FX, depth * (CY - v) / FY], axis=-1)
    pts[..., 1:] += rng.normal(0.0, noise, pts[..., 1:].shape) if noise else 0.0
    return pts.astype(dtype)


def mixed_hulls(frame: np.ndarray, seed: int) -> dict[int, np.ndarray]:
    """Clusters for an identity pose: subsets of the frame's own points (box faces through frame
    points), random blobs in view, and blobs reaching behind the camera (x <= 0)."""
    rng = np.random.default_rng(seed)
    flat = frame.reshape(-1, 3).astype(np.float64)
    finite = flat[np.all(np.isfinite(flat), axis=1)]
    clusters: dict[int, np.ndarray] = {}
    for cid in range(12):
        clusters[cid] = finite[rng.choice(len(finite), int(rng.integers(1, 40)))]
    for cid in range(12, 24):
        centre = rng.uniform([0.5, -6.0, -4.0], [12.0, 6.0, 4.0])
        clusters[cid] = centre + rng.normal(0.0, rng.uniform(0.05, 2.0), (30, 3))
    for cid in range(24, 30):  # straddling the camera plane
        clusters[cid] = rng.uniform([-2.0, -3.0, -2.0], [1.5, 3.0, 2.0], (20, 3))
    points = np.vstack(list(clusters.values()))
    labels = np.concatenate([np.full(len(v), k) for k, v in clusters.items()])
    return prepare_clusters(points, labels, list(clusters))


EVERY_BOX = LabelConfig(max_range_m=math.inf, min_points_inside=0)


def sorts(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Records every full-frame sort (the general path) of :func:`frame_labels`."""
    import pipeline.box_counts as counts_module

    calls: list[int] = []
    original = counts_module.sorted_by_x

    def spy(points: np.ndarray) -> np.ndarray:
        calls.append(1)
        return original(points)

    monkeypatch.setattr(counts_module, "sorted_by_x", spy)
    return calls


@pytest.mark.parametrize("seed", range(6))
def test_window_count_equals_full_count(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    dtype = np.float32 if seed % 2 == 0 else np.float64
    frame = back_projected(seed, dtype=dtype, noise=0.002 if seed >= 4 else 0.0)
    hulls = mixed_hulls(frame, seed)
    full = frame_labels(hulls, np.eye(4), frame, EVERY_BOX)
    assert sum(f.points_inside > 0 for f in full) >= 12  # boxes with points, faces on points
    calls = sorts(monkeypatch)
    tested: list[int] = []
    contains = Box3D.contains

    def spy(box: Box3D, points: np.ndarray) -> np.ndarray:
        tested.append(len(points))
        return contains(box, points)

    monkeypatch.setattr(Box3D, "contains", spy)
    assert frame_labels(hulls, np.eye(4), frame, EVERY_BOX, **INTRINSICS) == full
    assert calls == []  # no box needed the whole frame
    assert sum(tested) < len(full) * frame.size // 3  # boxes cut by the image borders
    # A box around one frame point is tested over a few pixels around it.
    row, col = np.argwhere(np.isfinite(frame[..., 0]))[len(tested)]
    one = {0: frame[row, col][None].astype(np.float64)}
    tested.clear()
    (label,) = frame_labels(one, np.eye(4), frame, EVERY_BOX, **INTRINSICS)
    assert label.points_inside >= 1 and tested[0] <= 9
    monkeypatch.setattr(Box3D, "contains", contains)
    # Moved and turned cameras: boxes cut by the image borders and by the camera plane.
    for k in range(4):
        pose = yaw_pose(25.0 * k - 40.0, (0.3 * k, -0.2 * k, 0.1))
        want = frame_labels(hulls, pose, frame, EVERY_BOX)
        assert frame_labels(hulls, pose, frame, EVERY_BOX, **INTRINSICS) == want
    # Default config (range, visibility) too.
    assert frame_labels(hulls, np.eye(4), frame, **INTRINSICS) == frame_labels(
        hulls, np.eye(4), frame
    )


def test_window_count_with_points_behind_or_off_their_rays(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    frame = back_projected(7)
    hulls = mixed_hulls(frame, 7)
    # Points behind the camera: boxes crossing x = 0 are counted over the whole frame.
    behind = frame.copy()
    behind[3, 5:40] = np.column_stack(
        [np.linspace(-1.5, 0.0, 35), np.linspace(-2, 2, 35), np.zeros(35)]
    )
    want = frame_labels(hulls, np.eye(4), behind, EVERY_BOX)
    assert any(f.points_inside > 0 and f.box.x - f.box.dx / 2 <= 0 for f in want)
    calls = sorts(monkeypatch)
    assert frame_labels(hulls, np.eye(4), behind, EVERY_BOX, **INTRINSICS) == want
    assert len(calls) == 1
    # Intrinsics that do not match the frame (points far off their pixels' rays): wider windows,
    # same counts.
    wrong = {**INTRINSICS, "cx_px": CX + 7.0, "fy_px": FY * 0.8}
    assert frame_labels(hulls, np.eye(4), frame, EVERY_BOX, **wrong) == frame_labels(
        hulls, np.eye(4), frame, EVERY_BOX
    )
    shuffled = frame.reshape(-1, 3)[np.random.default_rng(0).permutation(frame.size // 3)]
    shuffled = shuffled.reshape(frame.shape)
    assert frame_labels(hulls, np.eye(4), shuffled, EVERY_BOX, **INTRINSICS) == frame_labels(
        hulls, np.eye(4), shuffled, EVERY_BOX
    )
    # A tiny x: the offsets overflow float32, the whole frame is counted.
    tiny = frame.copy()
    tiny[0, 0] = [1e-38, 5.0, 0.0]
    assert frame_labels(hulls, np.eye(4), tiny, EVERY_BOX, **INTRINSICS) == frame_labels(
        hulls, np.eye(4), tiny, EVERY_BOX
    )
    # All NaN; no point in front of the camera.
    for empty in (np.full_like(frame, np.nan), -np.abs(frame)):
        assert frame_labels(hulls, np.eye(4), empty, EVERY_BOX, **INTRINSICS) == frame_labels(
            hulls, np.eye(4), empty, EVERY_BOX
        )


@pytest.mark.parametrize("seed", range(40))
def test_window_count_random_small_frames(seed: int) -> None:
    """Many small frames of random size, camera and box: the window never loses a point."""
    rng = np.random.default_rng(100 + seed)
    height, width = (int(n) for n in rng.integers(1, 30, 2))
    fx, fy = rng.uniform(5.0, 60.0, 2)
    cx, cy = rng.uniform(-3.0, width + 3.0), rng.uniform(-3.0, height + 3.0)
    depth = rng.uniform(0.2, 8.0, (height, width))
    depth[rng.random((height, width)) < 0.2] = np.nan
    u, v = np.arange(width)[None, :], np.arange(height)[:, None]
    frame = np.stack([depth, depth * (cx - u) / fx, depth * (cy - v) / fy], axis=-1)
    frame = frame.astype(np.float32 if seed % 3 else np.float64)
    camera = {"fx_px": fx, "fy_px": fy, "cx_px": cx, "cy_px": cy}
    finite = frame.reshape(-1, 3)[np.all(np.isfinite(frame.reshape(-1, 3)), axis=1)]
    clusters = [rng.uniform(-3.0, 9.0, (int(rng.integers(1, 9)), 3)) for _ in range(20)]
    if len(finite):
        clusters += [finite[rng.choice(len(finite), int(rng.integers(1, 4)))] for _ in range(20)]
    points = np.vstack(clusters).astype(np.float64)
    labels = np.concatenate([np.full(len(c), k) for k, c in enumerate(clusters)])
    hulls = prepare_clusters(points, labels, list(range(len(clusters))))
    pose = yaw_pose(float(rng.uniform(-30, 30)))
    for p in (np.eye(4), pose):
        want = frame_labels(hulls, p, frame, EVERY_BOX)
        assert frame_labels(hulls, p, frame, EVERY_BOX, **camera) == want


def test_intrinsics_arguments() -> None:
    frame = back_projected(1)
    hulls = mixed_hulls(frame, 1)
    want = frame_labels(hulls, np.eye(4), frame, EVERY_BOX)
    # Partial intrinsics and unorganized frames take the general path.
    assert frame_labels(hulls, np.eye(4), frame, EVERY_BOX, fx_px=FX, cx_px=CX) == want
    flat = frame.reshape(-1, 3)
    assert frame_labels(hulls, np.eye(4), flat, EVERY_BOX, **INTRINSICS) == want
    for bad in ({"fx_px": 0.0}, {"fy_px": -1.0}, {"cx_px": math.nan}, {"cy_px": math.inf}):
        with pytest.raises(ValueError, match="finite"):
            frame_labels(hulls, np.eye(4), frame, **{**INTRINSICS, **bad})
        with pytest.raises(ValueError, match="finite"):
            label_sequence(hulls, np.eye(4)[None], lambda k: frame, **{**INTRINSICS, **bad})
    with pytest.raises(ValueError, match="number"):
        frame_labels(hulls, np.eye(4), frame, **{**INTRINSICS, "fx_px": "52"})  # type: ignore[arg-type]


def test_label_sequence_with_intrinsics(tmp_path: Path) -> None:
    frame = back_projected(2)
    hulls = mixed_hulls(frame, 2)
    poses = np.array([yaw_pose(8.0 * k - 12.0, (0.2 * k, 0.0, 0.0)) for k in range(4)])
    store = ArrayStore(tmp_path / "seq")
    for k in range(len(poses)):
        store.write_frame(k, back_projected(10 + k))
    loader = StoredFrames(str(store.root)).points
    want = label_sequence(hulls, poses, loader)
    assert sum(len(f) for f in want) > 0
    assert label_sequence(hulls, poses, loader, **INTRINSICS) == want
    with ProcessPoolExecutor(2) as pool:
        assert label_sequence(hulls, poses, loader, executor=pool, **INTRINSICS) == want


# --- labels and sparse scans in one pass per frame (pipeline.export.prepare) -------------------


def _two_pass(store: ArrayStore, hulls: dict[int, np.ndarray], poses: np.ndarray) -> tuple:
    from pipeline.sparsify import StoredFrameSparsifier

    labels = label_sequence(hulls, poses, StoredFrames(str(store.root)).points, **INTRINSICS)
    task = StoredFrameSparsifier(str(store.root), SparsifyConfig(), image_width_px=80, **INTRINSICS)
    counts = [task(k) for k in range(len(poses))]
    return labels, counts


def test_label_and_sparsify_equals_the_two_passes(tmp_path: Path) -> None:
    from pipeline.export.prepare import PinholeCamera, label_and_sparsify
    from pipeline.store.layout import frame_key

    frame = back_projected(3)
    hulls = mixed_hulls(frame, 3)
    # Frame 4 looks away from every cluster and is 100 m off: no cluster in range, still sparsified.
    poses = np.array(
        [yaw_pose(8.0 * k - 12.0, (0.2 * k, 0.0, 0.0)) for k in range(4)]
        + [yaw_pose(180.0, (100.0, 0.0, 0.0))]
    )
    rng = np.random.default_rng(0)
    stores = [ArrayStore(tmp_path / name) for name in ("two", "one", "pool")]
    for k in range(len(poses)):
        points = back_projected(20 + k)
        colors = rng.integers(0, 256, points.shape, dtype=np.uint8) if k % 2 else None
        for store in stores:
            store.write_frame(k, points, colors)
    want_labels, want_counts = _two_pass(stores[0], hulls, poses)
    assert sum(len(f) for f in want_labels) > 0 and want_labels[4] == ()
    camera = PinholeCamera(image_width_px=80, **INTRINSICS)
    serial = label_and_sparsify(str(stores[1].root), hulls, poses, camera=camera)
    with ProcessPoolExecutor(2) as pool:
        pooled = label_and_sparsify(str(stores[2].root), hulls, poses, camera=camera, executor=pool)
    for got in (serial, pooled):
        assert tuple(f.labels for f in got) == want_labels
        assert [f.sparse_points for f in got] == want_counts
    for k in range(len(poses)):
        key = frame_key("sparse", k, "points")
        want = stores[0].path(key).read_bytes()
        assert stores[1].path(key).read_bytes() == want
        assert stores[2].path(key).read_bytes() == want
    assert np.any(np.asarray(stores[1].read(frame_key("sparse", 1, "points")))[:, 3] > 0)


def test_label_and_sparsify_checks_before_reading(tmp_path: Path) -> None:
    from pipeline.export.prepare import PinholeCamera, label_and_sparsify

    store = ArrayStore(tmp_path / "s")  # no frames: any read would fail with FileNotFoundError
    hulls = mixed_hulls(back_projected(1), 1)
    with pytest.raises(ValueError, match="poses"):
        label_and_sparsify(str(store.root), hulls, np.eye(4))
    for bad in (PinholeCamera(fx_px=-1.0), PinholeCamera(fx_px=52.0, cy_px=math.nan)):
        with pytest.raises(ValueError, match=r"fx_px must be > 0|finite"):
            label_and_sparsify(str(store.root), hulls, np.eye(4)[None], camera=bad)
    with pytest.raises(ValueError, match="hull of cluster 7"):
        label_and_sparsify(str(store.root), {7: np.zeros((0, 3))}, np.eye(4)[None])
    with pytest.raises(FileNotFoundError):
        label_and_sparsify(str(store.root), hulls, np.eye(4)[None])


def test_labels_job_with_sparsify_equals_the_two_stages(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    """``labels.generate`` with ``sparsify`` records what ``labels.generate`` + ``frames.sparsify``
    record: the same boxes and sparse frames, both audit entries, in one pass."""
    from app.jobs.worker import Worker
    from app.models import AuditEvent, JobStatus, Role
    from app.services import jobs as job_service
    from app.services import labeling, review
    from app.services.storage import sequence_store
    from pipeline.store.layout import frame_key, label_set_key
    from tests.support.pipeline import clustered, simulated_sequence

    sequence, _ = simulated_sequence(runtime, session, tmp_path)
    run = clustered(runtime, session, sequence, min_cluster_points=300)
    review.accept_all_proposed(session, cluster_set_id=run.id or 0, actor_id=None)
    sid, data_dir, n = sequence.id or 0, runtime.settings.data_dir, sequence.frame_count
    store = sequence_store(data_dir, sequence)
    two = labeling.generate_labels(
        session, data_dir=data_dir, sequence_id=sid, params=labeling.LabelParams(), actor_id=None
    )
    total = labeling.sparsify_sequence(
        session, data_dir=data_dir, sequence_id=sid, params=labeling.SparsifyParams(),
        actor_id=None,
    )  # fmt: skip
    keys = [frame_key("sparse", k, "points") for k in range(n)]
    sparse = [store.path(key).read_bytes() for key in keys]
    for key in keys:
        store.delete(key)
    job = job_service.enqueue(
        session, kind="labels.generate", params={"sequence_id": sid, "sparsify": {}},
        actor_id=None, actor_role=Role.lead,
    )  # fmt: skip
    assert Worker(engine=runtime.engine, settings=runtime.settings).run_once() is not None
    row = job_service.get_job(session, job_id=job.id or 0)
    session.refresh(row)
    assert row.status == JobStatus.succeeded, row.error
    assert row.result is not None
    assert row.result["sparse_points"] == total
    assert row.result["boxes"] == two.box_count > 0
    one = labeling.latest_label_set(session, sequence_id=sid)
    assert one is not None and one.id != two.id
    assert (one.frame_count, one.labeled_frame_count) == (two.frame_count, two.labeled_frame_count)
    np.testing.assert_array_equal(
        store.read(label_set_key(one.id or 0)), store.read(label_set_key(two.id or 0))
    )
    assert [store.path(key).read_bytes() for key in keys] == sparse
    actions = [a.action for a in session.exec(select(AuditEvent))]
    assert actions.count("labels.generate") == 2
    assert actions.count("sequence.sparsify") == 2
