"""Every recording format goes through the same ingest service (format detected automatically)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session

from app.models import Sequence
from app.runtime import Runtime
from app.services import ingest as ingest_service
from app.services.errors import InvalidInput
from pipeline.ingest.open import detect_format
from pipeline.io.sequence.folder import write_poses
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import POSES_KEY, frame_key
from tests.test_io_depth import make_folder as make_depth_folder
from tests.test_io_pointfiles import _poses, _write_o3d
from tests.test_io_rosbag import _simple_bag

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
KITTI02 = REALDATA / "kitti_odometry_02"


def _ingest(runtime: Runtime, session: Session, path: Path, name: str, **kw: object) -> Sequence:
    return ingest_service.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=path,
        name=name,
        actor_id=None,
        **kw,  # type: ignore[arg-type]
    )


def _store(runtime: Runtime, seq: Sequence) -> ArrayStore:
    return ArrayStore(runtime.settings.data_dir / seq.storage_dir)


@pytest.mark.realdata
@pytest.mark.skipif(not KITTI02.is_dir(), reason="../shared/realdata absent")
def test_kitti_stereo_pairs(runtime: Runtime, session: Session) -> None:
    assert detect_format(KITTI02) == "stereo"
    seq = _ingest(runtime, session, KITTI02, "kitti02")
    assert (seq.source_format, seq.frame_count) == ("stereo", 10)
    assert seq.calibration["fx"] == pytest.approx(718.856)
    assert seq.calibration["baseline"] == pytest.approx(0.532, abs=0.01)
    points = np.asarray(_store(runtime, seq).read(frame_key("frames", 0, "points")))
    assert points.shape == (376, 1241, 3)
    depth = points[..., 0][np.isfinite(points[..., 0])]
    assert 10.0 < float(np.median(depth)) < 20.0
    poses = _store(runtime, seq).read(POSES_KEY)
    # The car drives forward: along our camera x, and the world is z up.
    travel = poses[-1, :3, 3] - poses[0, :3, 3]
    assert travel[0] > 5.0
    assert abs(travel[2]) < 0.5


def test_depth_images(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    root = make_depth_folder(tmp_path / "depthrec", n=3)
    seq = _ingest(runtime, session, root, "depth1")
    assert (seq.source_format, seq.frame_count) == ("depth", 3)
    store = _store(runtime, seq)
    assert store.exists(frame_key("frames", 2, "colors"))


def test_point_files(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    root = tmp_path / "plys"
    root.mkdir()
    rng = np.random.default_rng(3)
    for i in range(3):
        _write_o3d(root / f"frame_{i}.ply", rng.uniform(0, 5, (50, 3)).astype(np.float32))
    times, poses = _poses(3)
    write_poses(root / "poses.txt", times, poses)
    seq = _ingest(runtime, session, root, "plys")
    assert (seq.source_format, seq.frame_count) == ("pointfiles", 3)
    assert _store(runtime, seq).read(frame_key("frames", 1, "points")).shape == (50, 3)


@pytest.mark.parametrize("ros1", [True, False])
def test_rosbags(runtime: Runtime, session: Session, tmp_path: Path, ros1: bool) -> None:
    bag = _simple_bag(tmp_path / ("rec.bag" if ros1 else "rec2"), ros1)
    seq = _ingest(runtime, session, bag, "bag", options={"max_time_gap_s": 0.01})
    assert (seq.source_format, seq.frame_count) == ("rosbag", 3)


def test_unknown_options_are_refused(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    bag = _simple_bag(tmp_path / "rec.bag", True)
    with pytest.raises(InvalidInput, match=r"unknown option\(s\) colour for format 'rosbag'"):
        _ingest(runtime, session, bag, "bag", options={"colour": 1})
    root = make_depth_folder(tmp_path / "depthrec", n=2)
    with pytest.raises(InvalidInput, match="depth_scale"):
        _ingest(runtime, session, root, "d", options={"depth_scale": -1.0})
