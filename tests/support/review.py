"""A tiny hand-made cluster run with a known map, labels and ground (exact review answers).

Map points (world, metres), 50 in all::

    0..24   ground grid x, y in {0, 2, 4, 6, 8}, z = 0 (index 5 * (x / 2) + y / 2)
    25..30  cluster A (label 0): trunk at (1, 1), z = 0.5 .. 3.0
    31..36  cluster B (label 1): trunk at (5, 5), z = 0.5 .. 3.0
    37..39  cluster D (label 2): trunk at (2, 7), z = 0.5, 1.0, 1.5
    40..42  cluster D (label 2): trunk at (3, 7), z = 0.5, 1.0, 1.5
    43      cluster D (label 2): foliage at (2.25, 7, 2.0) (nearer the first trunk)
    44..47  free: a missed tree at (8, 2), z = 0.5 .. 2.0
    48      cluster B (label 1): a stray point at (8.25, 2, 1)
    49      free: (9, 2, 1)

A and B are proposed, D is proposed; every value is exact in float32.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
from sqlmodel import Session

from app.models import Cluster, ClusterSet, ClusterSource, ClusterStatus, SequenceCreate
from app.services import sequences as sequence_service
from app.services.storage import current_labels_key, sequence_store
from pipeline.geometry.boxes import axis_aligned_from_points
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import MAP_POINTS_KEY, clusterset_ground_key, clusterset_labels_key

A_IDX = list(range(25, 31))
B_IDX = [*range(31, 37), 48]
D_IDX = list(range(37, 44))
FREE_TREE = [44, 45, 46, 47]
FREE_POINT = 49
GROUND_AT_8_2 = 21


def toy_points() -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32], npt.NDArray[np.bool_]]:
    pts: list[tuple[float, float, float]] = [
        (float(x), float(y), 0.0) for x in range(0, 10, 2) for y in range(0, 10, 2)
    ]
    zs = [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    pts += [(1.0, 1.0, z) for z in zs]
    pts += [(5.0, 5.0, z) for z in zs]
    pts += [(2.0, 7.0, z) for z in zs[:3]]
    pts += [(3.0, 7.0, z) for z in zs[:3]]
    pts += [(2.25, 7.0, 2.0)]
    pts += [(8.0, 2.0, z) for z in zs[:4]]
    pts += [(8.25, 2.0, 1.0), (9.0, 2.0, 1.0)]
    points = np.array(pts, dtype=np.float32)
    labels = np.full(len(points), -1, dtype=np.int32)
    labels[A_IDX], labels[B_IDX], labels[D_IDX] = 0, 1, 2
    ground = np.zeros(len(points), dtype=bool)
    ground[:25] = True
    return points, labels, ground


@dataclass
class ToyRun:
    sequence_id: int
    run_id: int
    a: int
    b: int
    d: int
    store: ArrayStore
    points: npt.NDArray[np.float32]
    labels: npt.NDArray[np.int32]

    def current_labels(self, session: Session) -> npt.NDArray[np.int32]:
        run = session.get(ClusterSet, self.run_id)
        assert run is not None
        session.refresh(run)
        return np.asarray(self.store.read(current_labels_key(run)))


def toy_run(session: Session, data_dir: Path, name: str = "toy") -> ToyRun:
    sequence = sequence_service.create_sequence(
        session, data=SequenceCreate(name=name), data_dir=data_dir, actor_id=None
    )
    points, labels, ground = toy_points()
    sequence.map_point_count = len(points)
    run = ClusterSet(
        sequence_id=sequence.id or 0, params={"min_cluster_points": 5}, cluster_count=3
    )
    session.add(run)
    session.flush()
    assert run.id is not None
    store = sequence_store(data_dir, sequence)
    store.write(MAP_POINTS_KEY, points)
    store.write(clusterset_labels_key(run.id), labels)
    store.write(clusterset_ground_key(run.id), ground)
    ids = []
    for label, idx in enumerate((A_IDX, B_IDX, D_IDX)):
        box = axis_aligned_from_points(points[idx])
        row = Cluster(
            cluster_set_id=run.id, label=label, status=ClusterStatus.proposed,
            source=ClusterSource.auto, point_count=len(idx),
            box_cx=box.x, box_cy=box.y, box_cz=box.z, box_dx=box.dx, box_dy=box.dy, box_dz=box.dz,
        )  # fmt: skip
        session.add(row)
        session.flush()
        ids.append(row.id or 0)
    session.commit()
    return ToyRun(sequence.id or 0, run.id, *ids, store=store, points=points, labels=labels)
