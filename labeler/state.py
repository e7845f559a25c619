"""What the review view shows of a sequence, loaded through ``app.services``.

* :class:`MapView`: the run's map in view coordinates with its level-of-detail subsets and the camera
  trajectory (loaded once per clustering run; the map does not change during review);
* :class:`RunState`: the run's clusters, point labels and progress at one moment (reloaded after every
  committed change).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from sqlalchemy.engine import Engine

from app.db.engine import session_scope
from app.models import ClusterStatus, ReviewProgress
from app.services import clustering, review
from app.services.review import view as review_view
from app.services.review.view import ViewStamp
from labeler.geometry import ViewFrame, voxel_downsample
from pipeline.geometry.boxes import Box3D

STATUS_COLORS: dict[ClusterStatus, tuple[int, int, int]] = {
    ClusterStatus.proposed: (255, 170, 0),  # amber: still to review
    ClusterStatus.accepted: (40, 200, 80),  # green
    ClusterStatus.deleted: (220, 40, 40),  # red
    ClusterStatus.candidate: (70, 140, 255),  # blue: small, not proposed
}
FREE_COLOR = (150, 150, 150)
GROUND_COLOR = (125, 100, 70)
TRAJECTORY_COLOR = (230, 60, 230)
SELECTED_COLOR = (20, 20, 20)  # black: viser's background is white
DRAW_COLOR = (0, 230, 230)
RECT_COLOR = (255, 255, 0)


@dataclass(frozen=True)
class ClusterInfo:
    """One cluster as the view shows it (world box)."""

    id: int
    label: int
    status: ClusterStatus
    version: int
    point_count: int
    box: Box3D
    diameter_m: float | None
    height_m: float | None
    source: str
    note: str

    def describe(self) -> str:
        """The dropdown entry: ``#id status points`` (and the trunk diameter when measured)."""
        text = f"#{self.id} {self.status} {self.point_count} pts"
        if self.diameter_m is not None:
            text += f" · ⌀ {self.diameter_m * 100:.0f} cm"
        return text


@dataclass
class MapView:
    """A run's map in view coordinates (float32), ground mask and LOD subsets."""

    run_id: int
    frame: ViewFrame
    points: npt.NDArray[np.float32]
    ground: npt.NDArray[np.bool_]
    lod: npt.NDArray[np.int64]
    """Indices of the non-ground points sent first (voxel-downsampled to the budget)."""
    ground_lod: npt.NDArray[np.int64]
    """Indices of the ground points shown by 'Toggle ground'."""
    trajectory: npt.NDArray[np.float32]
    """Camera positions per frame (M, 3), view coordinates."""

    @property
    def point_count(self) -> int:
        return len(self.points)

    def detail(self, budget: int, around: npt.NDArray[np.float64] | None) -> npt.NDArray[np.int64]:
        """Non-ground indices at full resolution: all of them when they fit the budget, else the
        ``budget`` nearest (in x-y) to ``around`` (view coordinates; the map centre when None)."""
        nonground = np.flatnonzero(~self.ground)
        if len(nonground) <= budget:
            return nonground
        centre = np.zeros(2) if around is None else np.asarray(around, dtype=np.float64)[:2]
        d2 = np.sum((self.points[nonground, :2].astype(np.float64) - centre) ** 2, axis=1)
        return np.sort(nonground[np.argpartition(d2, budget - 1)[:budget]])


@dataclass
class RunState:
    """A run's review state at one moment."""

    stamp: ViewStamp
    run_id: int
    labels_version: int
    labels: npt.NDArray[np.int32]
    clusters: dict[int, ClusterInfo]
    """Clusters with points of their own, by id (sorted by id)."""
    progress: ReviewProgress
    _color_lut: npt.NDArray[np.uint8] | None = field(default=None, repr=False)

    def colors(self, indices: npt.NDArray[np.int64]) -> npt.NDArray[np.uint8]:
        """Status colour of each map point (cluster points by status, the rest grey)."""
        if self._color_lut is None:
            top = int(
                max(
                    self.labels.max(initial=-1),
                    max((c.label for c in self.clusters.values()), default=-1),
                )
            )
            lut = np.tile(np.array(FREE_COLOR, dtype=np.uint8), (top + 2, 1))
            for info in self.clusters.values():
                lut[info.label + 1] = STATUS_COLORS[info.status]
            self._color_lut = lut
        labels = self.labels[indices].astype(np.int64)
        return self._color_lut[np.clip(labels, -1, len(self._color_lut) - 2) + 1]

    def boxes(self) -> tuple[list[int], npt.NDArray[np.float64]]:
        """Cluster ids and their world boxes ``[x y z dx dy dz yaw]`` (K, 7)."""
        ids = list(self.clusters)
        arr = np.array([self.clusters[i].box.as_array() for i in ids], dtype=np.float64)
        return ids, arr.reshape(-1, 7)

    def unreviewed(self) -> list[int]:
        return [i for i, c in self.clusters.items() if c.status == ClusterStatus.proposed]


def load_map(engine: Engine, data_dir: Path, *, sequence_id: int, lod_points: int) -> MapView:
    """The latest run's map. NotFound (sequence) / Conflict (no clustering run yet)."""
    with session_scope(engine) as session:
        run = review_view.view_run(session, sequence_id=sequence_id)
        assert run.id is not None
        arrays = review.load_run(session, data_dir=data_dir, cluster_set_id=run.id)
        world = arrays.points
        ground = arrays.ground.copy()
        trajectory = review_view.trajectory_positions(
            session, data_dir=data_dir, sequence_id=sequence_id
        )
    frame = ViewFrame.around(world[~ground] if np.any(~ground) else world)
    points = frame.to_view(world).astype(np.float32)
    nonground = np.flatnonzero(~ground)
    ground_idx = np.flatnonzero(ground)
    lod = nonground[voxel_downsample(points[nonground], lod_points)]
    ground_lod = (
        ground_idx[voxel_downsample(points[ground_idx], lod_points)]
        if len(ground_idx)
        else ground_idx
    )
    return MapView(
        run_id=run.id,
        frame=frame,
        points=points,
        ground=ground,
        lod=lod,
        ground_lod=ground_lod,
        trajectory=frame.to_view(trajectory).astype(np.float32),
    )


def load_state(engine: Engine, data_dir: Path, *, sequence_id: int) -> RunState:
    with session_scope(engine) as session:
        stamp = review_view.view_stamp(session, sequence_id=sequence_id)
        run = review_view.view_run(session, sequence_id=sequence_id)
        assert run.id is not None
        arrays = review.load_run(session, data_dir=data_dir, cluster_set_id=run.id)
        rows = clustering.list_clusters(session, cluster_set_id=run.id)
        progress = review.review_progress(session, sequence_id=sequence_id)
    clusters = {
        row.id: ClusterInfo(
            id=row.id,
            label=row.label,
            status=ClusterStatus(row.status),
            version=row.version,
            point_count=row.point_count,
            box=row.box3d,
            diameter_m=row.diameter_m,
            height_m=row.height_m,
            source=str(row.source),
            note=row.note,
        )
        for row in sorted(rows, key=lambda r: r.id or 0)
        if row.id is not None and row.point_count > 0
    }
    return RunState(
        stamp=stamp,
        run_id=run.id,
        labels_version=arrays.version,
        labels=arrays.labels,
        clusters=clusters,
        progress=progress,
    )
