"""The review view's surroundings: the legend's text, the cluster filter on measured clusters."""

from __future__ import annotations

from app.models import ClusterStatus
from labeler.chrome import legend_html
from labeler.cluster_filter import ClusterFilter
from labeler.state import ClusterInfo
from pipeline.geometry.boxes import Box3D


def _info(cid: int, status: ClusterStatus, points: int, diameter_m: float | None) -> ClusterInfo:
    box = Box3D(0.0, 0.0, 1.0, 0.3, 0.3, 2.0)
    return ClusterInfo(cid, cid, status, 1, points, box, diameter_m, 2.0, "auto", "")


def test_legend_explains_every_status_and_the_two_actions() -> None:
    html = legend_html()
    for status in ("proposed", "candidate", "accepted", "deleted"):
        assert f"<b>{status}</b>: " in html
    assert "<b>Promote</b>: a candidate becomes an accepted tree." in html
    assert "<b>Restore</b>: an accepted or deleted cluster goes back" in html


def test_filter_by_diameter_range_in_centimetres() -> None:
    clusters = [
        _info(1, ClusterStatus.proposed, 500, 0.12),
        _info(2, ClusterStatus.proposed, 900, 0.31),
        _info(3, ClusterStatus.candidate, 80, None),
        _info(4, ClusterStatus.accepted, 2000, 0.25),
    ]
    ids = lambda f, keep=None: [c.id for c in f.apply(clusters, keep=keep)]  # noqa: E731
    assert ids(ClusterFilter()) == [1, 2, 3, 4]
    assert ids(ClusterFilter(min_diameter_cm=20)) == [2, 4]
    assert ids(ClusterFilter(min_diameter_cm=20, max_diameter_cm=30)) == [4]
    assert ids(ClusterFilter(max_diameter_cm=30)) == [1, 4]
    assert ids(ClusterFilter(status="candidate")) == [3]
    assert ids(ClusterFilter(min_points=600), keep=3) == [2, 3, 4]
    assert clusters[0].describe() == "#1 proposed 500 pts · ⌀ 12 cm"
    assert clusters[2].describe() == "#3 candidate 80 pts"
