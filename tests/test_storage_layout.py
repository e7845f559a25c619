"""Tests for pipeline.store.layout: key helpers, key rules and the frame layout checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pipeline.io
from pipeline.store import arraystore, layout
from pipeline.store.arraystore import ArrayStore
from pipeline.store.layout import (
    check_frame,
    clusterset_labels_key,
    frame_key,
    validate_key,
    validate_prefix,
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


def test_public_api_unchanged() -> None:
    assert pipeline.io.__all__ == [
        "FRAME_PARTS",
        "MAP_COLORS_KEY",
        "MAP_POINTS_KEY",
        "ArrayInfo",
        "ArrayIntegrityError",
        "ArrayNotFoundError",
        "ArrayStore",
        "VerifyProblem",
        "VerifyReport",
        "clusterset_labels_key",
        "frame_key",
    ]
    for name in ("FRAME_PARTS", "MAP_POINTS_KEY", "frame_key", "clusterset_labels_key"):
        assert getattr(pipeline.io, name) is getattr(layout, name)
        assert getattr(arraystore, name) is getattr(layout, name)  # still importable there
    assert (layout.MAP_POINTS_KEY, layout.MAP_COLORS_KEY) == (
        "map/points",
        "map/colors",
    )
    assert dict(layout.FRAME_PARTS) == {"frames": ("points", "colors"), "sparse": ("points",)}


# ---------------------------------------------------------------- key rules
@pytest.mark.parametrize(
    "key",
    ["../x", "/abs", "a//b", "a\\b", "", "a b", "a/../b", "a/./b", ".hidden", "a/", "x.npy", "é"],
)
def test_bad_keys_rejected(store: ArrayStore, key: str, tmp_path: Path) -> None:
    arr = np.zeros(2)
    for call in (
        lambda: store.write(key, arr),
        lambda: store.read(key),
        lambda: store.exists(key),
        lambda: store.delete(key),
        lambda: store.path(key),
    ):
        with pytest.raises(ValueError, match="key"):
            call()
    assert all_files(tmp_path) == []


def test_non_string_key_and_bad_prefix(store: ArrayStore) -> None:
    with pytest.raises(ValueError, match="must be a str"):
        store.write(3, np.zeros(2))  # type: ignore[arg-type]
    for prefix in ("../", "/abs", "a b"):
        with pytest.raises(ValueError, match="prefix"):
            store.keys(prefix)


@pytest.mark.parametrize(
    "key",
    ["../x", "/abs", "a//b", "a\\b", "", "a b", "a/../b", "a/./b", ".hidden", "a/", "x.npy", "é"],
)
def test_validate_key_direct(key: str) -> None:
    with pytest.raises(ValueError, match="key"):
        validate_key(key)


def test_validate_key_and_prefix_accept() -> None:
    for key in ("map/points", "frames/000012.points", "clustersets/7/labels", "a-b_c.d"):
        assert validate_key(key) == key
    with pytest.raises(ValueError, match="1 to 1024"):
        validate_key("a" * 1025)
    for prefix in ("", "frames/", "frames/0001", "map"):
        assert validate_prefix(prefix) == prefix
    bad_prefixes: tuple[object, ...] = ("../", "/abs", "a b", 3)
    for bad in bad_prefixes:
        with pytest.raises(ValueError, match="prefix"):
            validate_prefix(bad)


# ---------------------------------------------------------------- frame layout
def test_frame_key_and_layout_keys() -> None:
    assert frame_key("frames", 12, "points") == "frames/000012.points"
    assert frame_key("sparse", 12, "points") == "sparse/000012.points"
    assert frame_key("frames", 999_999, "colors") == "frames/999999.colors"
    assert frame_key("frames", np.int64(7), "points") == "frames/000007.points"
    assert clusterset_labels_key(3) == "clustersets/3/labels"
    for kind, index, part in [
        ("map", 1, "points"),
        ("sparse", 1, "colors"),
        ("frames", 1, "depth"),
        ("frames", -1, "points"),
        ("frames", 1_000_000, "points"),
        ("frames", True, "points"),
        ("frames", 1.0, "points"),
    ]:
        with pytest.raises(ValueError, match=r"frame|part|kind"):
            frame_key(kind, index, part)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="clusterset"):
        clusterset_labels_key(-1)


def test_write_frame(store: ArrayStore) -> None:
    pts = organized_cloud()
    colors = np.full((4, 5, 3), 200, dtype=np.uint8)
    infos = store.write_frame(5, pts, colors)
    assert [i.key for i in infos] == ["frames/000005.colors", "frames/000005.points"]
    np.testing.assert_array_equal(store.read("frames/000005.colors"), colors)
    store.write_frame(5, pts)  # no colours: stale ones are removed
    assert store.keys() == ["frames/000005.points"]
    sparse = np.zeros((7, 4), dtype=np.float32)
    (info,) = store.write_frame(5, sparse, kind="sparse")
    assert info.key == "sparse/000005.points"
    assert info.shape == (7, 4)

    bad: list[tuple[np.ndarray, np.ndarray | None, str, str]] = [
        (pts.astype(np.float64), None, "frames", "float32"),
        (np.zeros((4, 4), np.float32), None, "frames", "shape"),
        (np.zeros((4, 5, 3), np.float32), None, "sparse", "shape"),
        (pts, colors.astype(np.float32), "frames", "uint8"),
        (pts, colors[:2], "frames", "colors shape"),
        (sparse, np.zeros((7, 4), np.uint8), "sparse", "no colors"),
    ]
    for points, cols, kind, message in bad:
        with pytest.raises(ValueError, match=message):
            store.write_frame(6, points, cols, kind=kind)
    assert not store.exists("frames/000006.points")
    assert not store.exists("frames/000006.colors")


def test_check_frame_returns_keys_without_writing() -> None:
    pts = organized_cloud()
    colors = np.zeros((4, 5, 3), dtype=np.uint8)
    assert check_frame("frames", 5, pts, colors) == ("frames/000005.points", "frames/000005.colors")
    assert check_frame("frames", 5, pts, None) == ("frames/000005.points", "frames/000005.colors")
    flat = np.zeros((9, 3), dtype=np.float32)
    assert check_frame("frames", 0, flat, None) == ("frames/000000.points", "frames/000000.colors")
    sparse = np.zeros((7, 4), dtype=np.float32)
    assert check_frame("sparse", 5, sparse, None) == ("sparse/000005.points", None)
    with pytest.raises(ValueError, match="frame index"):
        check_frame("frames", -1, pts, None)
    with pytest.raises(ValueError, match="points must be a float32 ndarray"):
        check_frame("frames", 1, pts.tolist(), None)
    with pytest.raises(ValueError, match="colors must be a uint8 ndarray"):
        check_frame("frames", 1, pts, colors.tolist())  # type: ignore[arg-type]
