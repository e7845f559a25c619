"""The one cluster row <-> box mapping: ``box_columns``, ``Cluster.box3d``, ``Cluster.set_box``."""

from __future__ import annotations

from app.models import Cluster
from app.models.cluster import BOX_COLUMNS, ClusterBase, box_columns
from pipeline.geometry.boxes import Box3D

BOX = Box3D(1.5, -2.25, 0.75, 0.4, 0.5, 6.0, yaw=0.3)


def test_box_columns_name_every_box_field_in_box3d_order() -> None:
    assert box_columns(BOX) == {
        "box_cx": 1.5,
        "box_cy": -2.25,
        "box_cz": 0.75,
        "box_dx": 0.4,
        "box_dy": 0.5,
        "box_dz": 6.0,
        "box_yaw": 0.3,
    }
    assert set(BOX_COLUMNS) == {f for f in ClusterBase.model_fields if f.startswith("box_")}


def test_a_row_made_from_box_columns_reads_the_box_back() -> None:
    row = Cluster(cluster_set_id=1, label=0, **box_columns(BOX))
    assert row.box3d == BOX
    assert (row.box.cx, row.box.dz, row.box.yaw) == (1.5, 6.0, 0.3)


def test_set_box_changes_only_the_box_columns() -> None:
    row = Cluster(cluster_set_id=1, label=4, point_count=12, **box_columns(BOX))
    moved = Box3D(-3.0, 4.0, 1.0, 1.0, 2.0, 3.0)
    row.set_box(moved)
    assert row.box3d == moved
    assert (row.box_cx, row.box_dy, row.box_yaw) == (-3.0, 2.0, 0.0)
    assert (row.label, row.point_count, row.cluster_set_id) == (4, 12, 1)
