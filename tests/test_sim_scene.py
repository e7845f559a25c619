"""Simulator geometry: scenes, exact ray intersections, trajectory and drift."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sim import (
    BREAST_HEIGHT_M,
    CameraIntrinsics,
    DriftConfig,
    HeightField,
    RayCaster,
    SceneConfig,
    TrajectoryConfig,
    drifted_poses,
    generate_scene,
    pixel_rays,
    ray_cone_t,
    ray_ellipsoid_t,
    ray_heightfield_t,
    walk_trajectory,
)
from pipeline.sim.primitives import ConeSet, EllipsoidSet, SurfaceClass
from pipeline.sim.scene import Scene

FLAT = HeightField(0.0, (0.0, 0.0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))


def _scene(cones: list[tuple], ground: HeightField = FLAT) -> Scene:
    """Scene with the given cones ``(start, end, r0, r1)`` and nothing else."""
    n = len(cones)
    start = np.array([c[0] for c in cones], float).reshape(n, 3)
    vec = np.array([c[1] for c in cones], float).reshape(n, 3) - start
    cone_set = ConeSet(
        start,
        vec,
        np.linalg.norm(vec, axis=1),
        [c[2] for c in cones],
        [c[3] for c in cones],
        np.arange(n),
        np.full(n, SurfaceClass.TRUNK),
        np.full((n, 3), 100),
    )
    empty = EllipsoidSet(np.zeros((0, 3)), np.zeros((0, 3)), [], [], np.zeros((0, 3)))
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    return Scene(SceneConfig(), ground, (), cone_set, empty, path)


# ---------------------------------------------------------------- exact intersections


@pytest.mark.parametrize(("distance_m", "radius_m"), [(5.0, 0.3), (2.0, 0.05), (12.5, 0.8)])
def test_ray_hits_vertical_cylinder_at_distance_minus_radius(distance_m, radius_m):
    ray = np.array([[1.0, 0.0, 0.0]], np.float32)
    t = ray_cone_t(ray, [distance_m, 0.0, -1.0], [0.0, 0.0, 1.0], 3.0, radius_m, radius_m)
    assert t[0] == pytest.approx(distance_m - radius_m, abs=1e-5)


def test_ray_cylinder_oblique_ray_matches_circle_geometry():
    # Ray in the x-y plane at angle a hits the circle |p - (d, 0)| = r at the near root.
    d, r, a = 6.0, 0.5, math.radians(3.0)
    ray = np.array([[1.0, math.tan(a), 0.0]], np.float32)  # forward component 1
    t = ray_cone_t(ray, [d, 0.0, -2.0], [0.0, 0.0, 1.0], 4.0, r, r)[0]
    ux, uy = math.cos(a), math.sin(a)
    along = d * ux - math.sqrt(r * r - (d * uy) ** 2)  # Euclidean distance to the hit
    assert t == pytest.approx(along * ux, abs=1e-4)  # t is the forward coordinate


def test_ray_cone_taper_and_ends():
    # Cone radius 0.4 at z = -1 down to 0.2 at z = 1: at z = 0 the radius is 0.3.
    ray = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.5], [1.0, 0.0, -0.5]], np.float32)
    t = ray_cone_t(ray, [5.0, 0.0, -1.0], [0.0, 0.0, 1.0], 2.0, 0.4, 0.2)
    assert t[0] == pytest.approx(5.0 - 0.3, abs=1e-5)
    # Rising ray z = 0.1 t meets the surface where 5 - t = r(z) = 0.3 - 0.1 z.
    rising = ray_cone_t(
        np.array([[1.0, 0.0, 0.1]], np.float32), [5.0, 0.0, -1.0], [0.0, 0.0, 1.0], 2.0, 0.4, 0.2
    )
    assert rising[0] == pytest.approx(4.7 / 0.99, abs=1e-5)
    assert np.isinf(t[1])  # passes above the top (z = 2.5 at x = 5)
    assert np.isinf(t[2])  # passes below the start
    behind = ray_cone_t(-ray[:1], [5.0, 0.0, -1.0], [0.0, 0.0, 1.0], 2.0, 0.4, 0.2)
    assert np.isinf(behind[0])


def test_ray_sphere_hits_at_distance_minus_radius():
    ray = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0]], np.float32)
    t = ray_ellipsoid_t(ray, [4.0, 0.0, 0.0], [0.5, 0.5, 0.5])
    assert t[0] == pytest.approx(3.5, abs=1e-5)
    assert np.isinf(t[1])


def test_ray_plane_ground_exact_and_bumpy_ground_residual():
    rays = np.array([[1.0, 0.0, -0.5], [1.0, 0.2, -0.1], [1.0, 0.0, 0.1]], np.float32)
    t = ray_heightfield_t(rays, [0.0, 0.0, 1.5], FLAT, t_max=30.0)
    assert t[0] == pytest.approx(3.0, abs=1e-4)
    assert t[1] == pytest.approx(15.0, abs=1e-3)
    assert np.isinf(t[2])
    rng = np.random.default_rng(3)
    bumpy = HeightField(
        0.1, (0.05, -0.02), rng.normal(0, 0.5, (4, 2)), rng.uniform(0, 6, 4), np.full(4, 0.1)
    )
    dirs = pixel_rays(CameraIntrinsics().resized(160, 90))
    origin = np.array([0.0, 0.0, 1.4])
    t = ray_heightfield_t(dirs, origin, bumpy, t_max=30.0)
    hit = np.isfinite(t)
    assert hit.mean() > 0.3
    p = origin + t[hit][:, None] * dirs[hit]
    assert np.max(np.abs(p[:, 2] - bumpy.height_m(p[:, 0], p[:, 1]))) < 2e-3
    # The hit is the first one: densely sampled heights before it stay above the ground.
    s = np.linspace(0.0, 1.0, 400)[None, :, None] * t[hit][:, None, None]
    q = origin + s * dirs[hit][:, None, :]
    above = q[..., 2] - bumpy.height_m(q[..., 0], q[..., 1])
    assert np.all(above[:, :-2] > -2e-3)


def test_raycaster_centre_pixel_sees_trunk_and_labels():
    intr = CameraIntrinsics(width_px=161, height_px=91, fx_px=100, fy_px=100, cx_px=80, cy_px=45)
    scene = _scene([((5.0, 0.0, -2.0), (5.0, 0.0, 6.0), 0.3, 0.3)])
    caster = RayCaster(scene, intr)
    pose = np.eye(4)
    pose[2, 3] = 1.35
    hits = caster.cast(pose)
    assert hits.depth_m[45, 80] == pytest.approx(4.7, abs=1e-4)
    assert caster.instance_lut[hits.surface[45, 80] + 1] == 0
    assert caster.semantic_lut[hits.surface[45, 80] + 1] == SurfaceClass.TRUNK
    # Bottom row sees the flat ground, top-left corner sees nothing.
    assert hits.depth_m[90, 10] == pytest.approx(1.35 * 100 / 45, rel=1e-3)
    assert np.isinf(hits.depth_m[0, 0])
    # A tree to the left (+y) appears left of the centre (u < cx).
    left = RayCaster(_scene([((5.0, 1.0, -2.0), (5.0, 1.0, 6.0), 0.2, 0.2)]), intr)
    cols = np.flatnonzero(left.cast(pose).surface[45] == 1)
    assert cols.size and cols.max() < 80


# ---------------------------------------------------------------- procedural scenes


def test_scene_is_deterministic_per_seed():
    cfg = SceneConfig(plot_size_m=30.0, n_trees=20)
    a = generate_scene(cfg, np.random.default_rng(5))
    b = generate_scene(cfg, np.random.default_rng(5))
    c = generate_scene(cfg, np.random.default_rng(6))
    assert a.trees == b.trees
    assert np.array_equal(a.cones.start, b.cones.start)
    assert a.trees != c.trees


def test_dbh_distribution_is_clipped_and_skewed_thin():
    cfg = SceneConfig(
        plot_size_m=80.0,
        n_trees=400,
        min_spacing_m=1.0,
        n_bushes=0,
        n_logs=0,
        branches_per_tree=0,
        low_foliage_per_tree=0,
    )
    scene = generate_scene(cfg, np.random.default_rng(0))
    dbh = np.array([t.dbh_m for t in scene.trees])
    assert len(dbh) >= 300
    assert dbh.min() >= 0.05 and dbh.max() <= 0.8
    assert np.mean(dbh) > np.median(dbh)  # right-skewed
    assert 0.14 < np.median(dbh) < 0.22
    assert np.mean(dbh < 0.3) > 0.75
    heights = np.array([t.height_m for t in scene.trees])
    assert np.corrcoef(dbh, heights)[0, 1] > 0.7
    assert all(0 <= t.lean_deg <= cfg.lean_max_deg for t in scene.trees)


def test_trees_keep_minimum_spacing_and_path_clearance():
    cfg = SceneConfig(plot_size_m=30.0, n_trees=120, min_spacing_m=2.0)
    scene = generate_scene(cfg, np.random.default_rng(1))
    xy = np.array([[t.x_m, t.y_m] for t in scene.trees])
    r = np.array([t.dbh_m / 2 for t in scene.trees])
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
    assert dist.min() >= 2.0
    assert np.all(dist >= r[:, None] + r[None] + 0.2)
    to_path = np.linalg.norm(xy[:, None] - scene.path_xy_m[None], axis=-1).min(axis=1)
    assert np.all(to_path >= cfg.path_clearance_m + r - 0.06)  # path sampled every 0.1 m
    assert np.all(np.abs(xy) <= 15.0)


def test_row_layout_gives_two_rows_along_the_path():
    cfg = SceneConfig(
        layout="rows", plot_size_m=30.0, row_spacing_m=5.0, row_tree_spacing_m=3.0, row_jitter_m=0.3
    )
    scene = generate_scene(cfg, np.random.default_rng(2))
    y = np.array([t.y_m for t in scene.trees])
    left, right = y[y > 0], y[y < 0]
    assert np.all(np.abs(np.abs(y) - 2.5) <= 0.3 + 1e-9)
    assert 8 <= len(left) <= 10 and 8 <= len(right) <= 10
    assert np.all(np.abs(scene.path_xy_m[:, 1]) < 0.6)


def test_trunk_radius_at_breast_height_is_half_dbh_and_tapers():
    scene = generate_scene(SceneConfig(n_trees=10, plot_size_m=20.0), np.random.default_rng(4))
    trunks = np.flatnonzero(scene.cones.semantic == SurfaceClass.TRUNK)
    assert len(trunks) == len(scene.trees)
    for tree, i in zip(scene.trees, trunks, strict=True):
        s_bh = BREAST_HEIGHT_M / math.cos(math.radians(tree.lean_deg))
        assert float(tree.radius_at_m(s_bh)) == pytest.approx(tree.dbh_m / 2)
        start = scene.cones.start[i]
        s_start = float((start - tree.point_at_m(0.0)) @ tree.axis)
        k = (scene.cones.radius_start_m[i] - scene.cones.radius_end_m[i]) / scene.cones.length_m[i]
        r_bh = scene.cones.radius_start_m[i] - k * (s_bh - s_start)
        assert r_bh == pytest.approx(tree.dbh_m / 2, rel=1e-9)
        assert scene.cones.radius_end_m[i] < scene.cones.radius_start_m[i]
        top = tree.point_at_m(tree.axis_length_m)
        assert top[2] - tree.base_z_m == pytest.approx(tree.height_m)
        assert tree.base_z_m == pytest.approx(float(scene.ground.height_m(tree.x_m, tree.y_m)))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"layout": "grid"},
        {"plot_size_m": 5.0},
        {"dbh_min_m": 0.0},
        {"n_trees": -1},
        {"slope_deg": 40.0},
        {"bump_wavelength_range_m": (10.0, 5.0)},
        {"top_radius_fraction": 0},
    ],
)
def test_scene_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError, match=r"must|layout|need"):
        SceneConfig(**kwargs)


# ---------------------------------------------------------------- trajectory and drift


def test_walk_speed_height_bob_and_orientation():
    scene = generate_scene(SceneConfig(plot_size_m=20.0), np.random.default_rng(0))
    cfg = TrajectoryConfig()
    traj = walk_trajectory(scene, cfg, 60.0, np.random.default_rng(1), n_frames=600)
    pos = traj.poses_c2w[:, :3, 3]
    speed = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1) * 60.0
    assert np.median(speed) == pytest.approx(1.0, abs=0.05)
    height = pos[:, 2] - scene.ground.height_m(pos[:, 0], pos[:, 1])
    assert height.min() >= 1.2 and height.max() <= 1.5
    assert np.ptp(height) == pytest.approx(2 * cfg.bob_amplitude_m, rel=0.2)
    rot = traj.poses_c2w[:, :3, :3]
    assert np.allclose(rot @ rot.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    forward = rot[:, :, 0]
    motion = np.diff(pos[:, :2], axis=0)
    cos = np.sum(forward[:-1, :2] * motion, axis=1) / (
        np.linalg.norm(forward[:-1, :2], axis=1) * np.linalg.norm(motion, axis=1)
    )
    assert np.all(cos > math.cos(math.radians(15)))
    assert np.all(forward[:, 2] < 0)  # pitched down by ~5 degrees
    assert np.allclose(traj.timestamps_s, np.arange(600) / 60.0)


def test_drift_grows_like_a_random_walk_and_is_seeded():
    t = np.arange(2000) / 60.0
    poses = np.tile(np.eye(4), (2000, 1, 1))
    poses[:, 0, 3] = t
    cfg = DriftConfig(jitter_m=0.0, heading="about_start")
    est = drifted_poses(t, poses, cfg, np.random.default_rng(0))
    again = drifted_poses(t, poses, cfg, np.random.default_rng(0))
    assert np.array_equal(est, again)
    err = np.linalg.norm(est[:, :3, 3] - poses[:, :3, 3], axis=1)
    assert err[0] < 1e-3 and err[-1] > err[10]
    assert np.allclose(est[:, :3, :3] @ est[:, :3, :3].transpose(0, 2, 1), np.eye(3))
    # Many seeds: the final error spread matches the random-walk intensities.
    finals = [drifted_poses(t, poses, cfg, np.random.default_rng(s))[-1, 1, 3] for s in range(200)]
    yaw_sigma = math.radians(cfg.yaw_walk_deg_per_sqrt_s) * math.sqrt(t[-1])
    expected = math.hypot(
        cfg.translation_walk_m_per_sqrt_s * math.sqrt(t[-1]), t[-1] * yaw_sigma
    )  # lateral error: walk + heading lever arm
    assert np.std(finals) == pytest.approx(expected, rel=0.25)


def test_translation_drift_is_smooth_but_spreads_like_the_walk():
    t = np.arange(4000) / 60.0
    poses = np.tile(np.eye(4), (4000, 1, 1))
    cfg = DriftConfig(jitter_m=0.0, yaw_walk_deg_per_sqrt_s=0.0)
    runs = np.array([drifted_poses(t, poses, cfg, np.random.default_rng(s))[:, 0, 3]
                     for s in range(200)])  # fmt: skip
    walk = cfg.translation_walk_m_per_sqrt_s
    tau = cfg.translation_correlation_s
    # Long run: the spread of a random walk (less the correlation time), T = 66.7 s.
    expected = walk * math.sqrt(t[-1] - tau * (1.0 - math.exp(-t[-1] / tau)))
    assert np.std(runs[:, -1]) == pytest.approx(expected, rel=0.2)
    # Frame to frame: steps of velocity * dt, far below the random walk's walk * sqrt(dt).
    steps = np.diff(runs, axis=1)
    assert np.std(steps) == pytest.approx(walk / math.sqrt(2.0 * tau) / 60.0, rel=0.2)
    assert np.std(steps) < 0.05 * walk * math.sqrt(1.0 / 60.0)
    rough = DriftConfig(jitter_m=0.0, yaw_walk_deg_per_sqrt_s=0.0, translation_correlation_s=0.0)
    plain = np.diff(drifted_poses(t, poses, rough, np.random.default_rng(0))[:, 0, 3])
    assert np.std(plain) == pytest.approx(walk * math.sqrt(1.0 / 60.0), rel=0.1)


def test_heading_drift_misdirects_each_step_not_the_past():
    t = np.arange(2000) / 60.0
    poses = np.tile(np.eye(4), (2000, 1, 1))
    poses[:, 0, 3] = t  # 1 m/s along +x
    cfg = DriftConfig(
        jitter_m=0.0, translation_walk_m_per_sqrt_s=0.0, vertical_walk_m_per_sqrt_s=0.0
    )
    assert cfg.heading == "increments"
    est = drifted_poses(t, poses, cfg, np.random.default_rng(0))
    yaw = np.arctan2(est[:, 1, 0], est[:, 0, 0])
    # Each estimated step is the true step (1/60 m along x) turned by that frame's heading error:
    # far into the walk, consecutive frames still move by one step, never by a lever arm.
    steps = np.diff(est[:, :3, 3], axis=0)
    turned = np.column_stack([np.cos(yaw[1:]), np.sin(yaw[1:]), np.zeros(len(yaw) - 1)]) / 60.0
    np.testing.assert_allclose(steps, turned, atol=1e-12)
    # The lateral error is the integrated heading error: std = s T^1.5 / sqrt(3).
    finals = [drifted_poses(t, poses, cfg, np.random.default_rng(s))[-1, 1, 3] for s in range(200)]
    s_rad = math.radians(cfg.yaw_walk_deg_per_sqrt_s)
    assert np.std(finals) == pytest.approx(s_rad * t[-1] ** 1.5 / math.sqrt(3), rel=0.25)
    with pytest.raises(ValueError, match="heading"):
        DriftConfig(heading="sideways")  # type: ignore[arg-type]
