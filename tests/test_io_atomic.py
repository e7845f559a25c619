"""``pipeline.store.atomic.write_atomic``: whole file or nothing, unique temporary names, fsync."""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO

import pytest

from pipeline.store import atomic
from pipeline.store.atomic import write_atomic


def test_writes_bytes_and_creates_parents(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b" / "file.bin"
    assert write_atomic(target, b"hello") == target
    assert target.read_bytes() == b"hello"
    assert sorted(p.name for p in target.parent.iterdir()) == ["file.bin"]


def test_writer_callable_gets_a_binary_file(tmp_path: Path) -> None:
    target = tmp_path / "file.bin"

    def write(f: BinaryIO) -> None:
        f.write(b"ab")
        f.write(b"cd")

    write_atomic(target, write)
    assert target.read_bytes() == b"abcd"


def test_replaces_an_existing_file(tmp_path: Path) -> None:
    target = tmp_path / "file.txt"
    target.write_bytes(b"old")
    write_atomic(target, b"new content")
    assert target.read_bytes() == b"new content"


def test_exception_leaves_old_file_and_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "file.txt"
    target.write_bytes(b"old")

    def half_then_fail(f: BinaryIO) -> None:
        f.write(b"partial")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError, match="disk on fire"):
        write_atomic(target, half_then_fail)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["file.txt"]


def test_exception_on_new_file_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "new.txt"

    def fail(f: BinaryIO) -> None:
        f.write(b"partial")
        raise ValueError("bad")

    with pytest.raises(ValueError, match="bad"):
        write_atomic(target, fail)
    assert list(tmp_path.iterdir()) == []


def test_failed_rename_leaves_no_temporary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "file.txt"
    target.write_bytes(b"old")

    def refuse(src: object, dst: object) -> None:
        raise OSError("rename refused")

    monkeypatch.setattr(atomic.os, "replace", refuse)
    with pytest.raises(OSError, match="rename refused"):
        write_atomic(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["file.txt"]


def test_temporary_names_are_unique_hidden_and_beside_the_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sources: list[Path] = []
    real_replace = os.replace

    def spy(src: str | Path, dst: str | Path) -> None:
        sources.append(Path(src))
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", spy)
    target = tmp_path / "file.txt"
    for i in range(5):
        write_atomic(target, str(i).encode())
    assert len(set(sources)) == 5
    for src in sources:
        assert src.parent == tmp_path
        assert src.name.startswith(".file.txt.") and src.name.endswith(".tmp")
    assert target.read_bytes() == b"4"


def test_fsyncs_the_file_then_the_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    if os.name != "posix":
        pytest.skip("directory fsync is POSIX only")
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src: str | Path, dst: str | Path) -> None:
        events.append(("replace", str(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    monkeypatch.setattr(atomic.os, "replace", replace)
    target = tmp_path / "file.txt"
    target.write_bytes(b"old")  # the directory exists: only the file and the directory are synced
    write_atomic(target, b"new")
    assert len(events) == 3
    (kind0, synced_file), (kind1, replaced), (kind2, synced_dir) = events
    assert (kind0, kind1, kind2) == ("fsync", "replace", "fsync")
    assert Path(synced_file).parent == tmp_path and Path(synced_file).name.endswith(".tmp")
    assert replaced == str(target)
    assert Path(synced_dir) == tmp_path


def test_non_durable_write_is_atomic_without_fsync(tmp_path: Path, monkeypatch) -> None:
    """``durable=False`` still replaces atomically (temp + rename) but never fsyncs."""
    import os

    from pipeline.store.atomic import sync_tree, write_atomic

    calls: list[int] = []
    monkeypatch.setattr(os, "fsync", lambda fd: calls.append(fd))
    target = tmp_path / "staged" / "a.bin"
    write_atomic(target, b"one", durable=False)
    write_atomic(target, b"two", durable=False)
    assert target.read_bytes() == b"two"
    assert calls == []
    assert [p.name for p in target.parent.iterdir()] == ["a.bin"]
    synced: list[bool] = []
    monkeypatch.setattr(os, "sync", lambda: synced.append(True))
    sync_tree(target.parent)
    assert synced == [True]
    with pytest.raises(ValueError, match="not a directory"):
        sync_tree(target)
