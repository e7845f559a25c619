"""Far discovery (issue 11 item 1): the long-range evidence map, trees found on it, their boxes.

A toy scene is ray cast analytically: flat ground (z = 0), one trunk (an upright cylinder of
radius 0.15 m at (8, 0)), a bush (a sphere of radius 0.4 m at (7, 2.5, 0.4)) and a second trunk
that is "known" already (radius 0.1 m at (6, -2)). Cameras 1.5 m above the ground look along +x
from a walk along y; depth noise is the stereo model's, seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.cluster.far import FarCamera, FarConfig, cylinder_hull, discover_far_trees
from pipeline.cluster.far_run import far_tree_feet, far_tree_hulls, find_far_trees
from pipeline.labels import cluster_boxes, label_sequence
from pipeline.mapping.far import FarMapConfig, far_map

FX, W, H = 120.0, 240, 120
NOISE_PX, BASELINE = 0.05, 0.12
TRUNK, TRUNK_R = np.array([8.0, 0.0]), 0.15
KNOWN, KNOWN_R = np.array([6.0, -2.0]), 0.1
BUSH, BUSH_R = np.array([7.0, 2.5, 0.4]), 0.4


def _pose(y: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (0.0, y, 1.5)
    return pose


POSES = np.array([_pose(y) for y in np.linspace(-3.0, 3.0, 13)])


def _cylinder_t(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    ox, oy = o[0] - c[0], o[1] - c[1]
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    disc = b**2 - 4 * a * (ox**2 + oy**2 - r**2)
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    return np.where((disc > 0) & (t > 0), t, np.inf)


def _frame(k: int) -> np.ndarray:
    """Frame k's noisy camera-frame points (N, 3): the first hit of each pixel's ray."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.column_stack([np.ones(u.size), -(u.ravel() - W / 2) / FX, -(v.ravel() - H / 2) / FX])
    o = POSES[k][:3, 3]
    t_ground = np.where(d[:, 2] < 0, -o[2] / np.minimum(d[:, 2], -1e-9), np.inf)
    t_trunk = _cylinder_t(o, d, TRUNK, TRUNK_R)
    t_known = _cylinder_t(o, d, KNOWN, KNOWN_R)
    oc = o - BUSH
    b = d @ oc
    a = np.sum(d * d, axis=1)
    disc = b**2 - a * (oc @ oc - BUSH_R**2)
    with np.errstate(invalid="ignore"):
        t_bush = np.where(disc > 0, (-b - np.sqrt(disc)) / a, np.inf)
    t = np.minimum.reduce([t_ground, t_trunk, t_known, t_bush])
    t = np.where(t * d[:, 0] <= 15.0, t, np.nan)  # x = depth; beyond 15 m: no depth
    depth = t * d[:, 0]
    rng = np.random.default_rng(k)
    noisy = depth + rng.normal(size=depth.shape) * NOISE_PX * depth**2 / (FX * BASELINE)
    return (d * noisy[:, None]).astype(np.float32)


def _every_other(k: int) -> np.ndarray:
    return _frame(2 * k)


CAMERA = FarCamera(FX, FX, W / 2, H / 2, W, H, stereo_noise_px=NOISE_PX, stereo_baseline_m=BASELINE)


@pytest.fixture(scope="module")
def far() -> object:
    return far_map(_frame, POSES, FarMapConfig(fx_px=FX, stereo_noise_px=NOISE_PX))


def test_far_map_weights_are_exact() -> None:
    """Two frames, one point each in the same voxel: evidence, info-weighted means, nearest."""
    points = {0: np.array([[2.0, 0.0, 0.0]]), 1: np.array([[4.0, 0.0, 0.0]])}
    poses = np.array([np.eye(4), np.eye(4)])
    poses[1][0, 3] = -2.0  # both points land at world (2.0, 0, 0)
    poses[1][1, 3] = 0.01  # ... 1 cm apart in y
    config = FarMapConfig(fx_px=100.0, voxel_m=0.05, edge_jump=None)
    fm = far_map(points.__getitem__, poses, config)
    assert len(fm.points) == 1 and fm.counts.tolist() == [2] and fm.frames_used == 2
    sigma = [max(0.3 * r**2 / (100 * 0.12), 0.05 / math.sqrt(2 * math.pi)) for r in (2.0, 4.0)]
    expected = sum(r**2 * s * math.sqrt(2 * math.pi) / (100**2 * 0.05**3)
                   for r, s in zip((2.0, 4.0), sigma, strict=True))  # fmt: skip
    assert fm.evidence[0] == pytest.approx(expected)
    w = np.array([2.0**-4, 4.0**-4])
    assert fm.info[0] == pytest.approx(w.sum())
    assert fm.points[0] == pytest.approx([2.0, np.dot(w, [0.0, 0.01]) / w.sum(), 0.0])
    assert fm.camera_xy[0] == pytest.approx(
        [np.dot(w, [0.0, -2.0]) / w.sum(), np.dot(w, [0.0, 0.01]) / w.sum()]
    )
    assert fm.nearest_m[0] == pytest.approx(2.0)


def test_far_map_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="fx_px"):
        FarMapConfig(fx_px=0.0)
    with pytest.raises(ValueError, match="poses"):
        far_map(_frame, np.eye(4), FarMapConfig(fx_px=FX))


def test_discovery_finds_the_far_trunk_not_the_bush_nor_the_known_tree(far: object) -> None:
    trees = discover_far_trees(
        far,  # type: ignore[arg-type]
        lambda xy: np.zeros(len(xy)),
        POSES,
        CAMERA,
        known_xy=[KNOWN],
        known_radius_m=[KNOWN_R],
    )
    assert len(trees) == 1
    (tree,) = trees
    assert np.hypot(*(tree.centre_xy - TRUNK)) < 0.05  # centre from the nearest views
    assert tree.diameter_m == pytest.approx(2 * TRUNK_R, abs=0.04)
    assert tree.base_z_m == 0.0
    assert tree.top_z_m > 2.3
    assert tree.nearest_m == pytest.approx(8.0 - TRUNK_R, abs=0.4)
    # Without the known tree it is found too; the bush (lower slices only) never is.
    both = discover_far_trees(far, lambda xy: np.zeros(len(xy)), POSES, CAMERA)  # type: ignore[arg-type]
    assert sorted(round(float(t.centre_xy[0])) for t in both) == [6, 8]
    assert all(np.hypot(*(t.centre_xy - BUSH[:2])) > 1.0 for t in both)


def test_discovery_rules_are_density_free(far: object) -> None:
    """A map of every other frame has half the evidence: the trunk is found with half the
    frames, and not when the rule asks for more frames than saw it."""
    half = far_map(_every_other, POSES[::2], FarMapConfig(fx_px=FX, stereo_noise_px=NOISE_PX))
    ground = lambda xy: np.zeros(len(xy))  # noqa: E731
    full = discover_far_trees(far, ground, POSES, CAMERA, known_xy=[KNOWN])  # type: ignore[arg-type]
    fewer = discover_far_trees(half, ground, POSES[::2], CAMERA, known_xy=[KNOWN])
    assert len(full) == len(fewer) == 1
    # Evidence counts frames (13 against 7, noise aside); per frame in view it is the same.
    assert 1.5 < full[0].evidence_frames / fewer[0].evidence_frames < 2.7
    assert full[0].seen_fraction == pytest.approx(fewer[0].seen_fraction, rel=0.35)
    strict = FarConfig(min_evidence_frames=2 * full[0].evidence_frames)
    assert discover_far_trees(far, ground, POSES, CAMERA, config=strict) == ()  # type: ignore[arg-type]


def test_cylinder_hull_box_is_the_diameter_at_any_yaw() -> None:
    hull = cylinder_hull((3.0, 1.0), 0.4, -0.2, 2.0, n=64)
    for yaw in np.linspace(0, np.pi / 2, 7):
        pose = np.eye(4)
        pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        box = cluster_boxes({0: hull}, pose)[0]
        assert box.dx == pytest.approx(0.4, abs=0.001) and box.dy == pytest.approx(0.4, abs=0.001)
        assert box.dz == pytest.approx(2.2)
    with pytest.raises(ValueError, match="diameter"):
        cylinder_hull((0, 0), 0.0, 0.0, 1.0)


def test_far_trees_are_labelled_where_a_frame_shows_them() -> None:
    """The whole stage on the toy walk, then per-frame labels: the far trunk gets a label in the
    frames that show it, standing on the ground, and none in a frame that does not."""
    found = find_far_trees(_frame, POSES, CAMERA, known_xy=[KNOWN], known_radius_m=[KNOWN_R])
    assert len(found.trees) == 1 and found.frames_used == len(POSES)
    hulls, feet = far_tree_hulls(found.trees, 7), far_tree_feet(found.trees, 7)
    assert list(hulls) == [7] and feet[7][2] == pytest.approx(found.trees[0].base_z_m)

    def frames(k: int) -> np.ndarray:
        return _frame(k) if k < len(POSES) else np.full((10, 3), np.nan, dtype=np.float32)

    poses = np.concatenate([POSES, POSES[:1]])
    per_frame = label_sequence(hulls, poses, frames, feet=feet)
    assert all(len(f) == 1 and f[0].cluster_id == 7 for f in per_frame[:-1])
    assert per_frame[-1] == ()
    for k, (label,) in enumerate(per_frame[:-1]):
        box = label.box
        assert box.z - box.dz / 2 == pytest.approx(-1.5, abs=0.1)
        assert np.hypot(box.x - TRUNK[0], box.y - (TRUNK[1] - POSES[k][1, 3])) < 0.05
