"""Tests for pipeline.store.arraystore: atomic, checksummed, lazily read numpy arrays."""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing
import os
import pickle
import struct
import threading
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from pipeline.store import arraystore
from pipeline.store.arraystore import (
    ArrayInfo,
    ArrayIntegrityError,
    ArrayNotFoundError,
    ArrayStore,
    VerifyProblem,
    frame_key,
    verify_array,
)


@pytest.fixture
def store(tmp_path: Path) -> ArrayStore:
    return ArrayStore(tmp_path / "seq")


def organized_cloud() -> np.ndarray:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(4, 5, 3)).astype(np.float32)
    pts[1, 2, :] = np.nan
    pts[3, 0, :] = np.nan
    return pts


def all_files(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())


def flip_last_byte(path: Path) -> None:
    with open(path, "r+b") as f:
        f.seek(-1, os.SEEK_END)
        b = f.read(1)
        f.seek(-1, os.SEEK_END)
        f.write(bytes([b[0] ^ 0xFF]))


# ---------------------------------------------------------------- round trips
def test_round_trip_organized_with_nan(store: ArrayStore) -> None:
    pts = organized_cloud()
    info = store.write("frames/000012.points", pts)
    assert info.shape == (4, 5, 3)
    assert info.dtype == "<f4"
    assert info.path == store.root / "frames" / "000012.points.npy"
    out = store.read("frames/000012.points")
    assert out.dtype == np.float32
    assert out.shape == (4, 5, 3)
    np.testing.assert_array_equal(out, pts)  # NaN positions must match too
    assert int(np.isnan(out).sum()) == 6
    np.testing.assert_array_equal(store.read("frames/000012.points", mmap=False), pts)


@pytest.mark.parametrize(
    ("array", "dtype_str"),
    [
        (np.arange(30, dtype=np.float32).reshape(10, 3), "<f4"),
        (np.arange(30, dtype=np.uint8).reshape(10, 3), "|u1"),
        (np.array([True, False, True]), "|b1"),
        (np.array([-1, 0, 7], dtype=np.int32), "<i4"),
        (np.zeros((0, 3), dtype=np.float32), "<f4"),
        (np.array(2.5, dtype=np.float64), "<f8"),
    ],
)
def test_round_trip_dtypes(store: ArrayStore, array: np.ndarray, dtype_str: str) -> None:
    info = store.write("map/x", array)
    assert info.dtype == dtype_str
    for mmap in (True, False):
        out = store.read("map/x", mmap=mmap)
        assert out.shape == array.shape
        assert out.dtype == array.dtype
        np.testing.assert_array_equal(out, array)


def test_mmap_read_returns_readonly_memmap(store: ArrayStore) -> None:
    pts = organized_cloud()
    store.write("frames/000001.points", pts)
    out = store.read("frames/000001.points")
    assert isinstance(out, np.memmap)
    assert not out.flags.writeable
    np.testing.assert_array_equal(np.asarray(out), pts)
    in_memory = store.read("frames/000001.points", mmap=False)
    assert not isinstance(in_memory, np.memmap)


def test_fortran_input_stored_in_c_order(store: ArrayStore) -> None:
    arr = np.asfortranarray(np.arange(12, dtype=np.float32).reshape(3, 4))
    info = store.write("map/points_f", arr)
    with open(info.path, "rb") as f:
        np.lib.format.read_magic(f)
        _, fortran_order, _ = np.lib.format.read_array_header_1_0(f)
    assert fortran_order is False
    np.testing.assert_array_equal(store.read("map/points_f"), arr)


def test_exact_toy_bytes_sha_and_metadata(store: ArrayStore) -> None:
    arr = np.arange(6, dtype="<i4").reshape(2, 3)
    header = "{'descr': '<i4', 'fortran_order': False, 'shape': (2, 3), }"
    header = header + " " * (128 - 10 - len(header) - 1) + "\n"
    expected = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode()
    expected += struct.pack("<6i", 0, 1, 2, 3, 4, 5)
    assert len(expected) == 152
    info = store.write("map/toy", arr)
    assert info.path.read_bytes() == expected
    assert info.size == 152
    assert info.sha256 == hashlib.sha256(expected).hexdigest()
    meta = json.loads((store.root / "map" / "toy.npy.meta.json").read_text())
    assert set(meta) == {"format", "size", "sha256", "shape", "dtype", "written_at"}
    assert meta["format"] == 1
    assert meta["size"] == 152
    assert meta["sha256"] == hashlib.sha256(expected).hexdigest()
    assert meta["shape"] == [2, 3]
    assert meta["dtype"] == "<i4"
    assert meta["written_at"].endswith("+00:00")
    assert store.info("map/toy") == info
    assert store.verify("map/toy") == info


def test_sha256_is_chunked(monkeypatch: pytest.MonkeyPatch) -> None:
    data = bytes(range(256)) * 10_000  # 2.56 MB
    sizes: list[int] = []

    class Recording(io.BytesIO):
        def read(self, size: int | None = -1, /) -> bytes:
            sizes.append(-1 if size is None else size)
            return super().read(size)

    assert arraystore._sha256_of(Recording(data)) == hashlib.sha256(data).hexdigest()
    assert all(0 < s <= 1 << 20 for s in sizes)
    assert len(sizes) == 4  # three chunks (1 MiB, 1 MiB, rest) and the empty read


# ---------------------------------------------------------------- corruption
def test_truncated_file_detected(store: ArrayStore) -> None:
    info = store.write("frames/000003.points", organized_cloud())
    size = info.size
    os.truncate(info.path, size - 100)
    with pytest.raises(ArrayIntegrityError) as exc:
        store.read("frames/000003.points")
    msg = str(exc.value)
    assert str(info.path) in msg
    assert f"truncated: expected {size} bytes, found {size - 100}" in msg
    assert exc.value.key == "frames/000003.points"
    with pytest.raises(ArrayIntegrityError, match="truncated"):
        store.info("frames/000003.points")


def test_appended_bytes_detected(store: ArrayStore) -> None:
    info = store.write("map/points", np.ones((5, 3), dtype=np.float32))
    with open(info.path, "ab") as f:
        f.write(b"\0" * 8)
    with pytest.raises(ArrayIntegrityError, match=f"size mismatch: expected {info.size} bytes"):
        store.read("map/points")


def test_altered_byte_detected_after_cached_read(store: ArrayStore) -> None:
    pts = organized_cloud()
    info = store.write("frames/000004.points", pts)
    np.testing.assert_array_equal(store.read("frames/000004.points"), pts)  # now cached
    st = info.path.stat()
    flip_last_byte(info.path)
    os.utime(info.path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert info.path.stat().st_size == st.st_size
    with pytest.raises(ArrayIntegrityError, match="checksum mismatch") as exc:
        store.read("frames/000004.points")
    assert str(info.path) in str(exc.value)
    assert info.sha256 in str(exc.value)


def test_cache_skips_rehash_but_verify_forces_it(
    store: ArrayStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[int] = []
    real = arraystore._sha256_of

    def counting(f: io.BufferedIOBase) -> str:
        calls.append(1)
        return real(f)  # type: ignore[arg-type]

    monkeypatch.setattr(arraystore, "_sha256_of", counting)
    info = store.write("map/points", np.arange(30, dtype=np.float32).reshape(10, 3))
    assert len(calls) == 1  # the write hashes what it put on disk
    store.read("map/points")
    store.read("map/points")
    assert len(calls) == 1  # seeded by the write: lazy reads do not rehash
    arraystore._cache.clear()
    store.read("map/points")
    store.read("map/points", mmap=False)
    assert len(calls) == 2  # one hash after the cache was cleared, then cached again
    store.verify("map/points")
    assert len(calls) == 3

    # Same size, same mtime: verify() must still catch the alteration.
    st = info.path.stat()
    flip_last_byte(info.path)
    os.utime(info.path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert info.path.stat().st_mtime_ns == st.st_mtime_ns
    with pytest.raises(ArrayIntegrityError, match="checksum mismatch"):
        store.verify("map/points")


def test_missing_metadata(store: ArrayStore) -> None:
    info = store.write("map/ground", np.array([True, False]))
    (store.root / "map" / "ground.npy.meta.json").unlink()
    with pytest.raises(ArrayIntegrityError, match="missing metadata") as exc:
        store.read("map/ground")
    assert str(info.path) in str(exc.value)
    with pytest.raises(ArrayIntegrityError, match="missing metadata"):
        store.info("map/ground")
    assert not store.exists("map/ground")
    assert store.keys() == []
    report = store.verify_all()
    assert report.ok == ()
    assert [p.key for p in report.problems] == ["map/ground"]
    assert "missing metadata" in report.problems[0].message


def test_missing_array_with_metadata(store: ArrayStore) -> None:
    info = store.write("map/ground", np.array([True, False]))
    info.path.unlink()
    with pytest.raises(ArrayIntegrityError, match="array file missing"):
        store.read("map/ground")
    assert store.exists("map/ground")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("shape", [3, 2], "shape mismatch"),
        ("dtype", "<u4", "dtype mismatch"),
        ("format", 2, "unreadable metadata"),
        ("sha256", None, "unreadable metadata"),
    ],
)
def test_tampered_metadata(store: ArrayStore, field: str, value: object, message: str) -> None:
    store.write("map/toy", np.arange(6, dtype="<i4").reshape(2, 3))
    meta_path = store.root / "map" / "toy.npy.meta.json"
    meta = json.loads(meta_path.read_text())
    if value is None:
        del meta[field]
    else:
        meta[field] = value
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ArrayIntegrityError, match=message):
        store.read("map/toy")


def test_garbage_metadata(store: ArrayStore) -> None:
    store.write("map/toy", np.zeros(3))
    (store.root / "map" / "toy.npy.meta.json").write_text("{not json")
    with pytest.raises(ArrayIntegrityError, match="unreadable metadata"):
        store.read("map/toy")


def test_missing_key(store: ArrayStore) -> None:
    with pytest.raises(ArrayNotFoundError) as exc:
        store.read("frames/000099.points")
    assert isinstance(exc.value, FileNotFoundError)
    assert exc.value.key == "frames/000099.points"
    assert "frames/000099.points" in str(exc.value)
    with pytest.raises(ArrayNotFoundError):
        store.info("frames/000099.points")
    with pytest.raises(ArrayNotFoundError):
        store.delete("frames/000099.points")
    store.delete("frames/000099.points", missing_ok=True)
    assert not store.exists("frames/000099.points")


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize(
    "array",
    [
        np.array([1, "a", None], dtype=object),
        np.array(["abc"]),
        np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4")]),
        np.array(["2024-01-01"], dtype="datetime64[D]"),
    ],
)
def test_non_numeric_dtypes_rejected(store: ArrayStore, array: np.ndarray) -> None:
    with pytest.raises(ValueError, match="only bool and numeric"):
        store.write("map/bad", array)
    assert not store.exists("map/bad")


def test_non_array_rejected(store: ArrayStore) -> None:
    with pytest.raises(ValueError, match="numpy ndarray"):
        store.write("map/bad", [1.0, 2.0])  # type: ignore[arg-type]


def test_root_must_be_directory(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        ArrayStore(f)


# ---------------------------------------------------------------- atomicity
def test_overwrite_replaces_atomically(store: ArrayStore) -> None:
    old = np.arange(12, dtype=np.float32).reshape(4, 3)
    new = np.full((2, 3), 7.0, dtype=np.float32)
    store.write("map/points", old)
    old_view = store.read("map/points")
    info = store.write("map/points", new)
    np.testing.assert_array_equal(old_view, old)  # an open map keeps the old file
    np.testing.assert_array_equal(store.read("map/points"), new)
    assert store.info("map/points") == info
    assert store.info("map/points").shape == (2, 3)


def test_crash_before_replace_keeps_old_pair(
    store: ArrayStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    old = np.arange(6, dtype=np.float32)
    store.write("map/points", old)

    def crash(src: object, dst: object) -> None:
        raise OSError("simulated crash")

    monkeypatch.setattr(arraystore.os, "replace", crash)
    with pytest.raises(OSError, match="simulated crash"):
        store.write("map/points", np.zeros(6, dtype=np.float32))
    monkeypatch.undo()
    np.testing.assert_array_equal(store.read("map/points"), old)
    assert all_files(store.root) == ["map/points.npy", "map/points.npy.meta.json"]


def test_crash_between_replaces_is_detected(
    store: ArrayStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    store.write("map/points", np.arange(6, dtype=np.float32))
    real_replace = os.replace

    def replace_array_only(src: str, dst: str) -> None:
        if str(dst).endswith(".meta.json"):
            raise OSError("simulated crash")
        real_replace(src, dst)

    monkeypatch.setattr(arraystore.os, "replace", replace_array_only)
    with pytest.raises(OSError, match="simulated crash"):
        store.write("map/points", np.zeros(6, dtype=np.float32))
    monkeypatch.undo()
    with pytest.raises(ArrayIntegrityError, match="checksum mismatch"):
        store.read("map/points")


def test_no_temp_files_left(store: ArrayStore) -> None:
    store.write("frames/000000.points", organized_cloud())
    store.write("frames/000000.points", organized_cloud())
    store.write("map/points", np.zeros((3, 3), dtype=np.float32))
    assert all_files(store.root) == [
        "frames/000000.points.npy",
        "frames/000000.points.npy.meta.json",
        "map/points.npy",
        "map/points.npy.meta.json",
    ]


def test_concurrent_writes_to_different_keys(store: ArrayStore) -> None:
    def work(t: int) -> list[ArrayInfo]:
        keys = [(frame_key("frames", t * 10 + i, "points"), t * 10 + i) for i in range(5)]
        return [store.write(k, np.full((50, 3), n, dtype=np.float32)) for k, n in keys]

    with ThreadPoolExecutor(max_workers=4) as pool:
        infos = [i for batch in pool.map(work, range(4)) for i in batch]
    assert len({i.key for i in infos}) == 20
    report = store.verify_all()
    assert report.passed
    assert len(report.ok) == 20
    for n in (0, 14, 33):
        np.testing.assert_array_equal(store.read(frame_key("frames", n, "points")), n)
    assert all(not name.startswith(".") for name in all_files(store.root))


def test_reads_during_overwrites_never_fail(store: ArrayStore) -> None:
    a = np.zeros((200, 3), dtype=np.float32)
    b = np.ones((200, 3), dtype=np.float32)
    store.write("map/points", a)
    stop = threading.Event()
    errors: list[BaseException] = []

    def writer() -> None:
        try:
            for i in range(20):
                store.write("map/points", b if i % 2 == 0 else a)
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)
        finally:
            stop.set()

    thread = threading.Thread(target=writer)
    thread.start()
    reads = 0
    while not stop.is_set() or reads == 0:
        out = np.asarray(store.read("map/points"))
        assert (out == 0).all() or (out == 1).all()
        reads += 1
    thread.join()
    assert errors == []


# ---------------------------------------------------------------- listing & maintenance
def test_keys_verify_all_total_bytes_delete(store: ArrayStore) -> None:
    assert store.keys() == []
    assert store.total_bytes() == 0
    infos = {
        k: store.write(k, np.arange(n, dtype=np.float32))
        for k, n in [
            ("frames/000010.points", 3),
            ("frames/000002.points", 6),
            ("frames/000002.colors", 9),
            ("map/points", 12),
        ]
    }
    assert store.keys() == [
        "frames/000002.colors",
        "frames/000002.points",
        "frames/000010.points",
        "map/points",
    ]
    assert store.keys("frames/00001") == ["frames/000010.points"]
    assert store.keys("map/") == ["map/points"]
    assert store.keys("nothing/") == []
    assert store.total_bytes() == sum(i.size for i in infos.values())
    assert store.total_bytes("map") == infos["map/points"].size
    assert store.total_bytes("map") == (store.root / "map" / "points.npy").stat().st_size

    flip_last_byte(infos["frames/000002.points"].path)
    report = store.verify_all()
    assert not report.passed
    assert report.ok == ("frames/000002.colors", "frames/000010.points", "map/points")
    assert len(report.problems) == 1
    problem = report.problems[0]
    assert isinstance(problem, VerifyProblem)
    assert problem.key == "frames/000002.points"
    assert "checksum mismatch" in problem.message
    assert store.verify_all("map").passed

    store.delete("frames/000002.points")
    assert not store.exists("frames/000002.points")
    assert not infos["frames/000002.points"].path.exists()
    assert not (store.root / "frames" / "000002.points.npy.meta.json").exists()
    assert store.keys("frames/") == ["frames/000002.colors", "frames/000010.points"]
    assert store.verify_all().passed


# ---------------------------------------------------------------- verify_array
def test_verify_array_messages(store: ArrayStore, tmp_path: Path) -> None:
    good = store.write("map/points", np.arange(30, dtype=np.float32).reshape(10, 3))
    bad = store.write("frames/000001.points", organized_cloud())
    store.write("map/ground", np.array([True, False]))
    (store.root / "map" / "ground.npy.meta.json").unlink()
    assert verify_array(store.root, "map/points") is None
    assert verify_array(str(store.root), "map/points") is None

    flip_last_byte(bad.path)
    message = verify_array(store.root, "frames/000001.points")
    assert message is not None
    assert message.startswith(f"{bad.path}: checksum mismatch")
    assert "missing metadata" in (verify_array(store.root, "map/ground") or "")
    missing = verify_array(store.root, "frames/000099.points")
    assert missing is not None
    assert "not found" in missing
    assert "frames/000099.points" in missing
    nowhere = verify_array(tmp_path / "no-such-root", "map/points")
    assert nowhere is not None
    assert "not found" in nowhere

    report = store.verify_all()
    assert report.ok == ("map/points",)
    assert {p.key: p.message for p in report.problems} == {
        "frames/000001.points": message,
        "map/ground": verify_array(store.root, "map/ground"),
    }
    assert good.path.exists()
    with pytest.raises(ValueError, match="key"):
        verify_array(store.root, "../x")


def test_verify_array_recomputes_checksum(store: ArrayStore) -> None:
    info = store.write("map/points", np.arange(30, dtype=np.float32).reshape(10, 3))
    store.read("map/points")  # cached
    st = info.path.stat()
    flip_last_byte(info.path)
    os.utime(info.path, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime
    assert "checksum mismatch" in (verify_array(store.root, "map/points") or "")


def test_verify_array_in_process_pool(store: ArrayStore) -> None:
    store.write("map/points", np.zeros((4, 3), dtype=np.float32))
    info = store.write("map/colors", np.zeros((4, 3), dtype=np.uint8))
    flip_last_byte(info.path)
    assert pickle.loads(pickle.dumps(verify_array)) is verify_array
    keys = ["map/points", "map/colors", "map/nothing"]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        results = list(pool.map(verify_array, [store.root] * len(keys), keys))
    assert results == [verify_array(store.root, k) for k in keys]
    assert results[0] is None
    assert "checksum mismatch" in (results[1] or "")
    assert "not found" in (results[2] or "")
