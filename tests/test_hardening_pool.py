"""Errors and staging folders across the process pool (issue 15, items 2 and 3)."""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import numpy as np
import pytest
from sqlmodel import Session

from app.runtime import Runtime
from app.services import ingest as ingest_service
from app.services import mapping as mapping_service
from app.services.errors import (
    AuthenticationRequired,
    Conflict,
    DomainError,
    InvalidInput,
    NotFound,
    PermissionDenied,
    StorageCorrupt,
    TooManyAttempts,
)
from pipeline.executor import Executor, ProcessPoolExecutor, SerialExecutor
from pipeline.store.arraystore import ArrayIntegrityError, ArrayNotFoundError, ArrayStore
from pipeline.store.layout import frame_key
from tests.support.folders import make_folder

ERRORS: list[BaseException] = [
    ArrayIntegrityError(
        "frames/000002.points", Path("/d/frames/000002.points.npy"), "truncated: expected 9 bytes"
    ),
    ArrayNotFoundError("map/points", Path("/d/map/points.npy")),
    DomainError("plain"),
    NotFound("sequence 3 not found"),
    Conflict("stale", current={"version": 4}),
    InvalidInput("bad"),
    AuthenticationRequired("not authenticated"),
    PermissionDenied("needs lead"),
    StorageCorrupt("frames/000002.points.npy: truncated"),
    TooManyAttempts("too many failed logins", retry_after_s=30),
]


@pytest.mark.parametrize("error", ERRORS, ids=lambda e: type(e).__name__)
def test_every_error_that_crosses_the_pool_pickles(error: BaseException) -> None:
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is type(error)
    assert str(copy) == str(error)
    assert vars(copy) == vars(error)


def test_not_found_error_keeps_its_filename_and_errno() -> None:
    error = ArrayNotFoundError("map/points", Path("/d/map/points.npy"))
    copy = pickle.loads(pickle.dumps(error))
    assert (copy.errno, copy.filename, copy.key) == (error.errno, error.filename, "map/points")
    assert isinstance(copy, FileNotFoundError)


def _ingest(runtime: Runtime, session: Session, src: Path, executor: Executor | None = None) -> int:
    sequence = ingest_service.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=src,
        name=src.name,
        actor_id=None,
        executor=executor,
    )
    return sequence.id or 0


def _fuse_message(runtime: Runtime, session: Session, sequence_id: int, executor: Executor) -> str:
    with pytest.raises(StorageCorrupt) as caught:
        mapping_service.fuse_sequence(
            session,
            data_dir=runtime.settings.data_dir,
            sequence_id=sequence_id,
            params=mapping_service.FuseParams(),
            actor_id=None,
            executor=executor,
        )
    return caught.value.detail


def test_truncated_frame_gives_the_same_message_in_the_pool_as_serially(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    sequence_id = _ingest(runtime, session, make_folder(tmp_path / "rec", frames=4))
    store = ArrayStore(runtime.settings.sequences_dir / str(sequence_id))
    path = store.root / (frame_key("frames", 2, "points") + ".npy")
    path.write_bytes(path.read_bytes()[:100])
    serial = _fuse_message(runtime, session, sequence_id, SerialExecutor())
    with ProcessPoolExecutor(2) as pool:
        pooled = _fuse_message(runtime, session, sequence_id, pool)
    assert pooled == serial
    assert serial.endswith("frames/000002.points.npy: truncated: expected 704 bytes, found 100")
    assert "\n" not in pooled


def test_failed_ingest_in_the_pool_leaves_no_staging_folder(
    runtime: Runtime, session: Session, tmp_path: Path
) -> None:
    src = make_folder(tmp_path / "rec", frames=12)
    bad = src / "pointcloud" / "000001.npz"
    with np.load(bad) as data:
        arrays = dict(data)
    arrays["points"] = arrays["points"].astype(np.float64)  # wrong dtype: frame 1 fails at once
    np.savez(bad, **arrays)
    with ProcessPoolExecutor(2, max_in_flight=12) as pool:
        with pytest.raises(InvalidInput, match=r"000001\.npz"):
            _ingest(runtime, session, src, pool)
        # Still inside the pool's lifetime: the other frames' tasks must be done by now.
        assert sorted(p.name for p in runtime.settings.sequences_dir.iterdir()) == []


def _slow_write(item: tuple[int, str]) -> int:
    index, folder = item
    if index == 0:  # fails once item 1 is surely running
        deadline = time.monotonic() + 30
        while not (Path(folder) / "1.started").exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        raise ValueError("frame 0: broken")
    (Path(folder) / f"{index}.started").write_text("x")
    time.sleep(1.0)
    (Path(folder) / f"{index}.done").write_text("x")
    return index


def test_pool_map_returns_only_after_running_items_finished(tmp_path: Path) -> None:
    items = [(i, str(tmp_path)) for i in range(2)]
    with ProcessPoolExecutor(2) as pool:
        with pytest.raises(ValueError, match="frame 0: broken"):
            pool.map(_slow_write, items)
        written = sorted(p.name for p in tmp_path.iterdir())
        assert written == ["1.done", "1.started"]  # item 1 was running and was waited for
