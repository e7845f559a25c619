"""Exact grid DBSCAN against scikit-learn's DBSCAN (the definition it follows)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from sklearn.cluster import DBSCAN

from pipeline.cluster.dbscan import dbscan


def _reference(points: np.ndarray, eps: float, min_samples: int) -> tuple[np.ndarray, np.ndarray]:
    model = DBSCAN(eps=eps, min_samples=min_samples).fit(points)
    core = np.zeros(len(points), dtype=bool)
    core[model.core_sample_indices_] = True
    return model.labels_, core


def _assert_same_clustering(points: np.ndarray, eps: float, min_samples: int) -> None:
    """Core flags and noise equal scikit-learn's, core clusters equal up to renaming, and each
    border point takes the cluster of a nearest core point within eps."""
    result = dbscan(points, eps_m=eps, min_samples=min_samples)
    ref_labels, ref_core = _reference(points, eps, min_samples)
    np.testing.assert_array_equal(result.core, ref_core)
    np.testing.assert_array_equal(result.labels < 0, ref_labels < 0)
    core = ref_core
    if core.any():
        pairs = np.unique(np.stack([result.labels[core], ref_labels[core]], axis=1), axis=0)
        # one-to-one: each of our clusters is exactly one of scikit-learn's
        assert len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
    border = np.flatnonzero(~core & (result.labels >= 0))
    if border.size:
        core_idx = np.flatnonzero(core)
        tree = cKDTree(points[core_idx])
        dist, _ = tree.query(points[border], k=1)
        assert np.all(dist <= eps)
        # the cluster of a nearest core point (any of them, when several are equally near)
        for i, d in zip(border, dist, strict=True):
            near = core_idx[tree.query_ball_point(points[i], d * (1 + 1e-12) + 1e-15)]
            assert result.labels[i] in set(result.labels[near])
    assert result.n_clusters == len(np.unique(ref_labels[ref_labels >= 0]))


@pytest.mark.parametrize(
    ("seed", "extent", "eps", "min_samples"),
    [
        (0, 1.0, 0.1, 10),
        (1, 1.5, 0.1, 10),
        (2, 2.0, 0.12, 5),
        (3, 3.0, 0.2, 3),
        (4, 1.2, 0.1, 1),
        (5, 1.0, 0.1, 80),  # beyond the k-NN width: ball counts
        (6, 4.0, 0.15, 2),
    ],
)
def test_matches_sklearn_on_uniform_points(
    seed: int, extent: float, eps: float, min_samples: int
) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(0, extent, size=(3000, 3))
    _assert_same_clustering(points, eps, min_samples)


@pytest.mark.parametrize("min_samples", [3, 10, 30])
def test_matches_sklearn_on_blobs_noise_and_thin_structures(min_samples: int) -> None:
    rng = np.random.default_rng(7)
    blobs = [rng.normal(centre, 0.05, size=(400, 3)) for centre in range(4)]
    noise = rng.uniform(-1, 5, size=(600, 3))
    # Chains and thin sheets: clusters held together only by pairs the grid cannot vouch for.
    t = np.linspace(0, 3, 400)
    chain = np.column_stack([t, np.sin(t), np.zeros_like(t)]) + rng.normal(0, 0.01, (400, 3))
    sheet = np.column_stack([rng.uniform(0, 2, 800), rng.uniform(0, 2, 800), np.full(800, 3.0)])
    points = np.vstack([*blobs, noise, chain, sheet])
    _assert_same_clustering(points, 0.1, min_samples)


@pytest.mark.parametrize("min_samples", [1, 2, 3, 5, 7, 8, 27])
def test_ties_at_exactly_eps(min_samples: int) -> None:
    """Integer coordinates and eps = 1: neighbours at exactly eps count (distance <= eps)."""
    rng = np.random.default_rng(8)
    grid = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    points = grid[rng.random(len(grid)) < 0.6].astype(np.float64)
    _assert_same_clustering(points, 1.0, min_samples)
    # On a full lattice every point has exactly 7 points within eps (itself and 6 at eps).
    full = dbscan(grid.astype(np.float64), eps_m=1.0, min_samples=7)
    interior = np.all((grid > 0) & (grid < 6), axis=1)
    assert full.core[interior].all()
    assert not full.core[~interior].any()
    assert full.n_clusters == 1


def test_ties_at_eps_between_two_clusters() -> None:
    """Two clusters whose nearest core points are exactly eps apart are one cluster."""
    a = np.array([[0.0, y, z] for y in range(3) for z in range(3)])
    b = a + np.array([3.0, 0.0, 0.0])
    bridge = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]])
    points = np.vstack([a, b, bridge])
    _assert_same_clustering(points, 1.0, 2)
    assert dbscan(points, eps_m=1.0, min_samples=2).n_clusters == 1
    apart = np.vstack([a, b + np.array([0.5, 0.0, 0.0])])
    _assert_same_clustering(apart, 1.0, 2)
    assert dbscan(apart, eps_m=1.0, min_samples=2).n_clusters == 2


@pytest.mark.parametrize("eps", [0.1, 1.0, 3.0])
def test_grid_shortcuts_never_reach_past_eps(eps: float) -> None:
    """Pairs along the grid's worst-case diagonal just beyond eps are not neighbours, just within
    eps they are (the cells' "sure" neighbours must really be within eps)."""
    for direction in ([2.0, 2.0, 1.0], [1.0, 2.0, 2.0], [2.0, 1.0, 2.0], [3.0, 0.0, 0.0]):
        unit = np.asarray(direction) / np.linalg.norm(direction)
        for scale, neighbours in ((1 + 1e-7, False), (1 - 1e-7, True)):
            points = np.vstack([np.zeros(3), unit * eps * scale])
            result = dbscan(points, eps_m=eps, min_samples=2)
            assert result.core.tolist() == [neighbours, neighbours]
            assert result.n_clusters == int(neighbours)


def test_dense_clumps_joined_by_one_pair_near_eps() -> None:
    """Dense clumps (every point core from the cell counts alone) that only a pair just under eps
    joins, at many positions against the grid: the exact pair tests must find that pair."""
    rng = np.random.default_rng(11)
    eps = 0.1
    for trial in range(60):
        clump = rng.normal(0, 0.001, size=(80, 3))
        if trial % 2:  # along an axis, where the gap spans the most blocks
            gap = rng.uniform(0.092, 0.0995)
            direction = np.eye(3)[trial % 3]
        else:
            gap = rng.uniform(0.08, 0.099)
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
        shift = rng.uniform(-1, 1, 3)
        far = -rng.uniform(0.5, 1.0, 3)  # sets the grids' origin: the pair at any phase
        points = np.vstack([clump, clump + direction * gap, clump + far]) + shift
        _assert_same_clustering(points, eps, 10)


def test_dense_surfaces_like_a_fused_map() -> None:
    """Trunk-like cylinders and a ground sheet sampled at 2 cm, with noise: the case it is for."""
    rng = np.random.default_rng(9)
    parts = []
    for cx, cy, r in [(0.0, 0.0, 0.15), (0.8, 0.1, 0.1), (2.0, 1.0, 0.25)]:
        angle = rng.uniform(0, 2 * np.pi, 4000)
        z = rng.uniform(0.5, 3.0, 4000)
        parts.append(np.column_stack([cx + r * np.cos(angle), cy + r * np.sin(angle), z]))
    parts.append(
        np.column_stack([rng.uniform(-1, 3, 3000), rng.uniform(-1, 2, 3000), np.zeros(3000)])
    )
    parts.append(rng.uniform([-1, -1, 0], [3, 2, 3], size=(1500, 3)))
    points = np.vstack(parts) + rng.normal(0, 0.005, (sum(len(p) for p in parts), 3))
    _assert_same_clustering(points, 0.1, 10)


def test_labels_numbered_by_first_appearance_and_deterministic() -> None:
    rng = np.random.default_rng(10)
    points = np.vstack([rng.normal(5, 0.03, (50, 3)), rng.normal(0, 0.03, (50, 3))])
    first = dbscan(points, eps_m=0.1, min_samples=5)
    again = dbscan(points, eps_m=0.1, min_samples=5)
    np.testing.assert_array_equal(first.labels, again.labels)
    assert first.labels[0] == 0
    assert first.labels[50] == 1
    shuffled = rng.permutation(len(points))
    other = dbscan(points[shuffled], eps_m=0.1, min_samples=5)
    assert other.labels[0] == 0
    np.testing.assert_array_equal(other.core, first.core[shuffled])


def test_edge_cases_and_validation() -> None:
    empty = dbscan(np.zeros((0, 3)))
    assert empty.labels.shape == (0,)
    assert empty.n_clusters == 0
    single = dbscan(np.zeros((1, 3)), min_samples=1)
    assert single.labels.tolist() == [0]
    lonely = dbscan(np.array([[0.0, 0, 0], [5.0, 0, 0]]), min_samples=2)
    assert lonely.labels.tolist() == [-1, -1]
    assert not lonely.core.any()
    duplicates = dbscan(np.zeros((10, 3)), min_samples=10)
    assert duplicates.labels.tolist() == [0] * 10
    with pytest.raises(ValueError, match="shape"):
        dbscan(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="eps_m"):
        dbscan(np.zeros((4, 3)), eps_m=0)
    with pytest.raises(ValueError, match="min_samples"):
        dbscan(np.zeros((4, 3)), min_samples=0)
    with pytest.raises(ValueError, match="finite"):
        dbscan(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))


@pytest.mark.parametrize("min_samples", [2, 6, 12])
def test_quantised_points_on_cell_boundaries(min_samples: int) -> None:
    """Coordinates on a 1 cm lattice with eps 6 cm: many points lie exactly on cell sides (eps / 3 is
    just over 2 cm) and many distances tie exactly, for the per-point bounds and exact counts."""
    rng = np.random.default_rng(12)
    points = np.round(rng.uniform(0, 0.6, size=(2500, 3)), 2)
    _assert_same_clustering(points, 0.06, min_samples)


@pytest.mark.parametrize("shortcuts", [False, True])
def test_specks_beside_dense_clusters(monkeypatch: pytest.MonkeyPatch, shortcuts: bool) -> None:
    """Dense clumps with small groups of core points around them at about eps: the groups are
    joined (or not) by the witness pairs of their cells, with the cell shortcuts or with every
    neighbour count tested point by point."""
    from pipeline.cluster import dbscan as module

    monkeypatch.setattr(module, "_SHORTCUTS", shortcuts)
    rng = np.random.default_rng(13)
    parts = [rng.normal(centre, 0.02, size=(600, 3)) for centre in ([0, 0, 0], [0.5, 0, 0])]
    for _ in range(40):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        centre = direction * rng.uniform(0.06, 0.16) + [0.5 * rng.integers(0, 2), 0, 0]
        parts.append(centre + rng.normal(0, 0.01, size=(int(rng.integers(3, 12)), 3)))
    points = np.vstack([*parts, rng.uniform(-0.3, 0.8, size=(300, 3))])
    for min_samples in (3, 5, 10):
        _assert_same_clustering(points, 0.1, min_samples)


def test_shortcuts_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Dense cells taken as core and cells wholly in reach counted without tests give exactly the
    labels and core flags of testing every neighbour."""
    from pipeline.cluster import dbscan as module

    rng = np.random.default_rng(14)
    points = np.vstack([rng.normal(0, 0.08, size=(800, 3)), rng.uniform(-0.5, 0.5, (800, 3))])
    expected = dbscan(points, eps_m=0.1, min_samples=8)
    monkeypatch.setattr(module, "_SHORTCUTS", False)
    tested = dbscan(points, eps_m=0.1, min_samples=8)
    np.testing.assert_array_equal(tested.labels, expected.labels)
    np.testing.assert_array_equal(tested.core, expected.core)
    _assert_same_clustering(points, 0.1, 8)


def test_far_from_the_origin() -> None:
    """Large coordinates (a map in projected metres): cells and bounds stay exact."""
    rng = np.random.default_rng(15)
    points = rng.uniform(0, 1.5, size=(3000, 3)) + np.array([512_345.0, 6_712_345.0, 250.0])
    _assert_same_clustering(points, 0.1, 10)
