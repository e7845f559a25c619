"""Ingest of sequence folders: round trip, and a corpus of malformed inputs that change nothing."""

from __future__ import annotations

import hashlib
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session, func, select

from app.models import AuditEvent, Frame, Sequence, SequenceStatus
from app.runtime import Runtime
from app.services import ingest as ingest_service
from app.services.errors import Conflict, InvalidInput
from pipeline.io.sequence.folder import read_frame
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import POSES_KEY, TIMESTAMPS_KEY, frame_key
from tests.support.folders import make_folder


def _ingest(runtime: Runtime, session: Session, path: Path, name: str = "plot") -> Sequence:
    return ingest_service.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=path,
        name=name,
        actor_id=None,
    )


def _snapshot(runtime: Runtime, session: Session) -> tuple[object, ...]:
    """Every file under the data directory (but the database) with its hash, and row counts."""
    files = {}
    for p in sorted(runtime.settings.data_dir.rglob("*")):
        if p.is_file() and not p.name.startswith("arborist.db"):
            files[str(p.relative_to(runtime.settings.data_dir))] = hashlib.sha256(
                p.read_bytes()
            ).hexdigest()
    counts = tuple(
        session.exec(select(func.count()).select_from(m)).one() for m in (Sequence, Frame)
    )
    return files, counts


def test_round_trip(runtime: Runtime, session: Session, tmp_path: Path) -> None:
    src = make_folder(tmp_path / "rec", frames=4)
    seq = _ingest(runtime, session, src)
    assert seq.status == SequenceStatus.ready
    assert (seq.frame_count, seq.source_format) == (4, "folder")
    assert seq.calibration["fx"] == 5.0
    assert seq.calibration["image_width"] == 8
    store = ArrayStore(runtime.settings.data_dir / seq.storage_dir)
    assert seq.storage_dir == f"sequences/{seq.id}"
    for i in range(4):
        original = read_frame(src / "pointcloud" / f"{i:06d}.npz")
        stored = store.read(frame_key("frames", i, "points"))
        np.testing.assert_array_equal(stored, original.points)
        np.testing.assert_array_equal(store.read(frame_key("frames", i, "colors")), original.colors)
    poses = store.read(POSES_KEY)
    assert poses.shape == (4, 4, 4)
    assert poses[3, 0, 3] == pytest.approx(1.5)
    np.testing.assert_allclose(store.read(TIMESTAMPS_KEY), [0.0, 0.1, 0.2, 0.3])
    frames = session.exec(select(Frame).where(Frame.sequence_id == seq.id)).all()
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert frames[0].point_count == 5 * 8  # the first row is NaN sky
    assert frames[2].pose[3] == pytest.approx(1.0)
    gt = runtime.settings.data_dir / seq.storage_dir / "ground_truth" / "trees.csv"
    assert gt.read_text() == (src / "ground_truth" / "trees.csv").read_text()
    assert not list(runtime.settings.sequences_dir.glob(".incoming-*"))
    event = session.exec(select(AuditEvent).where(AuditEvent.action == "sequence.ingest")).one()
    assert event.after is not None
    assert event.after["frames"] == 4


def _rewrite(path: Path, old: str, new: str) -> None:
    path.write_text(path.read_text().replace(old, new))


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _drop_pose_line(root: Path) -> None:
    lines = (root / "poses.txt").read_text().splitlines()
    (root / "poses.txt").write_text("\n".join(lines[:-1]) + "\n")


def _swap_timestamps(root: Path) -> None:
    lines = (root / "poses.txt").read_text().splitlines()
    parts = [ln.split() for ln in lines]
    parts[1][0], parts[2][0] = parts[2][0], parts[1][0]
    (root / "poses.txt").write_text("\n".join(" ".join(p) for p in parts) + "\n")


def _set_pose_value(root: Path, line: int, column: int, value: str) -> None:
    parts = [ln.split() for ln in (root / "poses.txt").read_text().splitlines()]
    parts[line][column] = value
    (root / "poses.txt").write_text("\n".join(" ".join(p) for p in parts) + "\n")


def _save_frame(root: Path, index: int, **arrays: np.ndarray) -> None:
    np.savez(root / "pointcloud" / f"{index:06d}.npz", **arrays)  # type: ignore[arg-type]


def _symlink_outside(root: Path) -> None:
    outside = root.parent / "elsewhere.npz"
    shutil.copyfile(root / "pointcloud" / "000001.npz", outside)
    (root / "pointcloud" / "000001.npz").unlink()
    os.symlink(outside, root / "pointcloud" / "000001.npz")


def _empty(root: Path) -> None:
    (root / "poses.txt").write_text("")
    for p in (root / "pointcloud").iterdir():
        p.unlink()


Mutation = Callable[[Path], None]

BAD_INPUTS: list[tuple[str, Mutation, str]] = [
    ("missing calibration", lambda r: (r / "calibration.yaml").unlink(), "calibration.yaml"),
    ("calibration key missing", lambda r: _rewrite(r / "calibration.yaml", "fx:", "fxx:"), "fx"),
    ("zero focal length", lambda r: _rewrite(r / "calibration.yaml", "fy: 5.0", "fy: 0.0"), "calibration.yaml"),
    ("calibration not yaml", lambda r: (r / "calibration.yaml").write_text("fx: [1, 2\n"), "calibration.yaml"),
    ("missing poses", lambda r: (r / "poses.txt").unlink(), "poses.txt"),
    ("wrong pose columns", lambda r: _set_pose_value(r, 1, 7, "1 2"), "poses.txt"),
    ("NaN pose", lambda r: _set_pose_value(r, 2, 1, "nan"), "poses.txt"),
    ("inf pose", lambda r: _set_pose_value(r, 2, 3, "inf"), "poses.txt"),
    ("zero quaternion", lambda r: [_set_pose_value(r, 0, c, "0") for c in (4, 5, 6, 7)], "poses.txt"),
    ("non-monotonic timestamps", _swap_timestamps, "poses.txt"),
    ("frame/pose count mismatch", _drop_pose_line, "poses"),
    ("missing frame file", lambda r: (r / "pointcloud" / "000002.npz").unlink(), "3 frame files"),
    ("truncated frame", lambda r: _truncate(r / "pointcloud" / "000003.npz"), "000003.npz"),
    ("float64 points", lambda r: _save_frame(r, 1, points=np.zeros((6, 8, 3))), "000001.npz"),
    ("wrong shape", lambda r: _save_frame(r, 1, points=np.zeros((6, 8, 2), np.float32)), "000001.npz"),
    ("size differs from calibration", lambda r: _save_frame(r, 0, points=np.zeros((5, 8, 3), np.float32)), "000000.npz"),
    ("no points array", lambda r: _save_frame(r, 2, pts=np.zeros((6, 8, 3), np.float32)), "000002.npz"),
    ("bad colour dtype", lambda r: _save_frame(r, 2, points=np.zeros((6, 8, 3), np.float32), colors=np.zeros((6, 8, 3), np.float32)), "000002.npz"),
    ("frame outside the folder", _symlink_outside, "outside the sequence folder"),
    ("empty sequence", _empty, "rec"),
    ("unknown format", lambda r: shutil.rmtree(r / "pointcloud"), "unknown recording format"),
]  # fmt: skip


@pytest.mark.parametrize(("case", "mutate", "expected"), BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_reported_and_changes_nothing(
    runtime: Runtime,
    session: Session,
    tmp_path: Path,
    case: str,
    mutate: Mutation,
    expected: str,
) -> None:
    _ingest(runtime, session, make_folder(tmp_path / "good", frames=2), name="existing")
    src = make_folder(tmp_path / "rec", frames=4)
    mutate(src)
    before = _snapshot(runtime, session)
    with pytest.raises(InvalidInput) as info:
        _ingest(runtime, session, src, name="new")
    assert expected in info.value.detail, info.value.detail
    assert _snapshot(runtime, session) == before
    assert not list(runtime.settings.sequences_dir.glob(".incoming-*"))


def test_missing_folder_and_bad_name_and_duplicate(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    src = make_folder(tmp_path / "rec", frames=2)
    _ingest(runtime, session, src, name="plot")
    before = _snapshot(runtime, session)
    with pytest.raises(InvalidInput, match="no such file or directory"):
        _ingest(runtime, session, tmp_path / "nope", name="other")
    with pytest.raises(InvalidInput, match="name"):
        _ingest(runtime, session, src, name="../escape")
    with pytest.raises(Conflict, match="'plot' already exists"):
        _ingest(runtime, session, src, name="plot")
    with pytest.raises(InvalidInput, match="unknown format 'xyz'"):
        ingest_service.ingest_sequence(
            session,
            sequences_dir=runtime.settings.sequences_dir,
            data_dir=runtime.settings.data_dir,
            path=src,
            name="other",
            fmt="xyz",
            actor_id=None,
        )
    assert _snapshot(runtime, session) == before


def test_failure_in_the_middle_cleans_up(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    src = make_folder(tmp_path / "rec", frames=4)
    before = _snapshot(runtime, session)

    def stop(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest_service.ingest_sequence(
            session,
            sequences_dir=runtime.settings.sequences_dir,
            data_dir=runtime.settings.data_dir,
            path=src,
            name="plot",
            actor_id=None,
            on_progress=stop,
        )
    assert _snapshot(runtime, session) == before


def test_import_path_must_be_inside_an_import_root(tmp_path: Path) -> None:
    root = tmp_path / "incoming"
    (root / "a").mkdir(parents=True)
    assert ingest_service.check_import_path(root / "a", [root]) == (root / "a").resolve()
    from app.services.errors import PermissionDenied

    with pytest.raises(PermissionDenied, match="outside the import folders"):
        ingest_service.check_import_path(root / ".." / "b", [root])
