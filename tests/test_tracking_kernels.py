"""The compiled tracker's edges: bad input leaves it intact, its arrays grow, conflicts are
resolved as :func:`~pipeline.tracking.associate.associate` resolves them."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.tracking import FieldOfView, TrackerConfig, TreeTracker, associate

WIDE = FieldOfView(horizontal_fov_deg=120.0, max_range_m=30.0)


def _grid(n: int) -> np.ndarray:
    """``n`` detections on a grid 1 m apart in front of the camera, (n, 6)."""
    k = np.arange(n)
    return np.column_stack(
        [5.0 + k // 10, (k % 10) - 4.5, np.full(n, -1.3), np.full(n, 0.3), np.full(n, 4.0),
         np.full(n, 0.9)]
    )  # fmt: skip


@pytest.mark.parametrize("bad", ["detections", "pose"])
def test_non_finite_input_raises_and_changes_nothing(bad: str) -> None:
    tracker = TreeTracker(TrackerConfig(), WIDE)
    for k in range(3):
        tracker.step(k, _grid(4), np.eye(4))
    before = (tracker.x, tracker.P, tracker.track_ids, tracker.tree_map().observations)
    det, pose = _grid(4), np.eye(4)
    if bad == "detections":
        det[2, 3] = np.nan
    else:
        pose[0, 3] = np.inf
    with pytest.raises(ValueError, match="finite"):
        tracker.step(3, det, pose)
    after = (tracker.x, tracker.P, tracker.track_ids, tracker.tree_map().observations)
    for a, b in zip(before, after, strict=True):
        np.testing.assert_array_equal(a, b)
    out = tracker.step(3, _grid(4), np.eye(4))  # the same frame again, now valid
    assert out.matched.all() and out.track_ids.tolist() == [0, 1, 2, 3]


def test_arrays_grow_past_their_first_capacity() -> None:
    tracker = TreeTracker(TrackerConfig(min_hits=2), WIDE)
    out = tracker.step(0, _grid(150), np.eye(4))  # more than the initial 64 columns
    assert out.track_ids.tolist() == list(range(150))
    out = tracker.step(1, _grid(150), np.eye(4))
    assert out.matched.all() and out.confirmed.all()
    # the camera turns away: all 150 confirmed tracks leave the view at once (archive grows)
    turned = np.diag([-1.0, -1.0, 1.0, 1.0])
    assert len(tracker.step(2, np.zeros((0, 6)), turned)) == 0
    tree_map = tracker.tree_map()
    assert tree_map.ids.tolist() == list(range(150))
    np.testing.assert_allclose(tree_map.x_m, _grid(150)[:, 0])


def test_conflicts_follow_the_hungarian_rule() -> None:
    # two tracks 0.2 m apart and two detections between them: both detections are gated by
    # both tracks; the assignment of associate() on the same distances must be taken
    tracker = TreeTracker(TrackerConfig(min_hits=1), WIDE)
    first = np.array([[5.0, 0.0, -1.3, 0.3, 4.0, 1.0], [5.0, 0.2, -1.3, 0.3, 4.0, 1.0]])
    tracker.step(0, first, np.eye(4))
    x, p = tracker.x, tracker.P
    second = np.array([[5.0, 0.17, -1.3, 0.3, 4.0, 1.0], [5.0, 0.04, -1.3, 0.3, 4.0, 1.0]])
    r = np.diag(np.square(TrackerConfig().measurement_sd_m))
    s = p + np.diag(np.square(TrackerConfig().process_sd_m)) + r
    z = second[:, [0, 1, 3]]
    d2 = np.einsum("nmi,nij,nmj->nm", z[None] - x[:, None], np.linalg.inv(s), z[None] - x[:, None])
    assert (d2 <= TrackerConfig().gate).all()  # a real conflict
    want = associate(d2, TrackerConfig().gate)
    assert want.detections.tolist() == [1, 0]  # the crossing pairing
    out = tracker.step(1, second, np.eye(4))
    assert out.matched.all() and out.track_ids.tolist() == [0, 1]
    np.testing.assert_allclose(out.rows[:, 4], [0.02, 0.185], atol=0.02)
