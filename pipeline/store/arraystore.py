"""Checksummed, atomically written numpy arrays on disk (point data never enters the database).

An :class:`ArrayStore` manages ``.npy`` files below one root directory; in the product the
root is ``<data_dir>/sequences/<sequence_id>/``. Every array ``<key>.npy`` has a sidecar
``<key>.npy.meta.json`` holding its size, SHA-256, shape and dtype. Which keys exist, and the
key rules every call applies, live in :mod:`pipeline.store.layout`; the errors and result records
in :mod:`pipeline.store.records` (both re-exported here); the temporary-file, fsync and SHA-256
helpers in :mod:`pipeline.store.atomic`.

Writes go to a uniquely named temporary file in the target directory, are fsynced and then
moved into place with :func:`os.replace`, array first, sidecar second. Reads are lazy
(memory-mapped) and verified against the sidecar; the SHA-256 check is cached per process
by file identity so repeated reads of a large map stay cheap. See ``docs/storage.md``.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.store.atomic import CHUNK_BYTES as CHUNK_BYTES
from pipeline.store.atomic import create_synced, ensure_dir_synced, fsync_dir, temp_paths
from pipeline.store.atomic import sha256_of as _sha256_of
from pipeline.store.fence import check_fence
from pipeline.store.layout import (
    FRAME_PARTS,
    MAP_COLORS_KEY,
    MAP_POINTS_KEY,
    check_frame,
    clusterset_labels_key,
    frame_key,
    validate_key,
    validate_prefix,
)
from pipeline.store.records import (
    ArrayInfo,
    ArrayIntegrityError,
    ArrayNotFoundError,
    VerifyProblem,
    VerifyReport,
)

__all__ = [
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
    "verify_array",
]

METADATA_FORMAT = 1
ARRAY_SUFFIX = ".npy"
META_SUFFIX = ".npy.meta.json"
_ALLOWED_KINDS = frozenset("biufc")  # bool, signed, unsigned, float, complex
_CACHE_MAX = 65_536
_READ_ATTEMPTS = 5
_Load = Literal["none", "mmap", "memory"]
_cache: dict[tuple[str, int, int, int, int], str] = {}
_cache_lock = threading.Lock()


def _cache_id(path: Path, st: os.stat_result) -> tuple[str, int, int, int, int]:
    return (str(path), st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _cache_put(ident: tuple[str, int, int, int, int], sha: str) -> None:
    with _cache_lock:
        if len(_cache) >= _CACHE_MAX:
            _cache.pop(next(iter(_cache)))
        _cache[ident] = sha


def _check_size(key: str, path: Path, expected: int, found: int) -> None:
    if found != expected:
        what = "truncated" if found < expected else "size mismatch"
        raise ArrayIntegrityError(key, path, f"{what}: expected {expected} bytes, found {found}")


class ArrayStore:
    """Numpy arrays under ``root``, addressed by relative POSIX keys (``.npy`` is added).

    Parameters
    ----------
    root : Path or str
        Root directory, e.g. ``<data_dir>/sequences/<sequence_id>``. Created on first write.

    Notes
    -----
    Concurrent writers to *different* keys (threads or processes) are safe. Writes to the
    *same* key must be serialised by the caller; an interleaving is detected on read as an
    :class:`ArrayIntegrityError`, never returned silently.
    """

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root).absolute()
        if self.root.exists() and not self.root.is_dir():
            raise ValueError(f"array store root {self.root} exists and is not a directory")

    def __repr__(self) -> str:
        return f"ArrayStore({str(self.root)!r})"

    def path(self, key: str) -> Path:
        """Absolute path of the ``.npy`` file for ``key`` (whether or not it exists)."""
        return self.root / (validate_key(key) + ARRAY_SUFFIX)

    def _meta_path(self, key: str) -> Path:
        return self.root / (key + META_SUFFIX)

    # ------------------------------------------------------------------ writing
    def write(self, key: str, array: np.ndarray) -> ArrayInfo:
        """Atomically store ``array`` under ``key``, replacing any previous array.

        Parameters
        ----------
        key : str
            Relative POSIX key, e.g. ``"frames/000012.points"``.
        array : ndarray of any shape, bool or numeric dtype
            Stored in C order with ``np.save(allow_pickle=False)``.

        Returns
        -------
        info : ArrayInfo
            Size and SHA-256 of the file as written to disk.
        """
        path = self.path(key)
        if not isinstance(array, np.ndarray):
            raise ValueError(f"array for {key!r} must be a numpy ndarray, got {type(array)}")
        if array.dtype.kind not in _ALLOWED_KINDS or array.dtype.fields is not None:
            raise ValueError(
                f"array for {key!r} has dtype {array.dtype}; only bool and numeric are allowed"
            )
        arr = array if array.flags.c_contiguous else np.copy(array, order="C")
        ensure_dir_synced(path.parent)
        meta_path = self._meta_path(key)
        with temp_paths(path, meta_path) as (tmp_arr, tmp_meta):
            with create_synced(tmp_arr) as f:
                np.save(f, arr, allow_pickle=False)
            with open(tmp_arr, "rb") as f:
                sha, st = _sha256_of(f), os.fstat(f.fileno())
            meta = {
                "format": METADATA_FORMAT,
                "size": st.st_size,
                "sha256": sha,
                "shape": list(arr.shape),
                "dtype": arr.dtype.str,
                "written_at": datetime.now(UTC).isoformat(),
            }
            with create_synced(tmp_meta) as f:
                f.write(json.dumps(meta).encode("utf-8"))
            # Array first, sidecar second: a crash in between pairs the new array with the
            # old sidecar (or none), which read() reports as a mismatch.
            check_fence()
            os.replace(tmp_arr, path)
            os.replace(tmp_meta, meta_path)
        fsync_dir(path.parent)
        final = os.stat(path)
        if final.st_ino == st.st_ino:
            _cache_put(_cache_id(path, final), sha)
        return ArrayInfo(key, path, st.st_size, sha, tuple(arr.shape), arr.dtype.str)

    def write_frame(
        self,
        index: int,
        points: np.ndarray,
        colors: np.ndarray | None = None,
        *,
        kind: str = "frames",
    ) -> tuple[ArrayInfo, ...]:
        """Store one frame's arrays under :func:`frame_key` keys, checking the layout.

        Parameters
        ----------
        index : int
            Frame index, ``0 <= index <= 999999``.
        points : ndarray, float32
            ``kind="frames"``: shape (H, W, 3) organized or (N, 3), metres, camera frame,
            NaN = no depth. ``kind="sparse"``: shape (N, 4), columns x y z intensity.
        colors : ndarray of shape points.shape, uint8, default=None
            Only for ``kind="frames"``. When None, stale colours of this frame are deleted.
        kind : {"frames", "sparse"}, default="frames"

        Returns
        -------
        infos : tuple of ArrayInfo
            Colours (if given) first, then points; points are written last so that
            ``exists(frame_key(kind, index, "points"))`` implies a complete frame.
        """
        points_key, colors_key = check_frame(kind, index, points, colors)
        infos: list[ArrayInfo] = []
        if colors_key is not None:
            if colors is None:
                self.delete(colors_key, missing_ok=True)
            else:
                infos.append(self.write(colors_key, colors))
        infos.append(self.write(points_key, points))
        return tuple(infos)

    # ------------------------------------------------------------------ reading
    def read(self, key: str, *, mmap: bool = True) -> np.ndarray:
        """Load a verified array.

        Parameters
        ----------
        key : str
        mmap : bool, default=True
            True: return a read-only ``np.memmap`` (lazy; the SHA-256 check is cached per
            process by file identity). False: load into memory.

        Raises
        ------
        ArrayNotFoundError
            Neither the array nor its sidecar exists.
        ArrayIntegrityError
            Missing sidecar or array, size, shape, dtype or checksum mismatch.
        """
        array = self._checked(key, full=False, load="mmap" if mmap else "memory")[1]
        if array is None:  # pragma: no cover - load != "none" always returns an array
            raise RuntimeError(f"no array loaded for {key!r}")
        return array

    def verify(self, key: str) -> ArrayInfo:
        """Recompute the full SHA-256 (ignoring the cache) and check the sidecar; see read()."""
        return self._checked(key, full=True, load="none")[0]

    def info(self, key: str) -> ArrayInfo:
        """Sidecar contents for ``key``; checks that the array file exists with that size."""
        path = self.path(key)
        meta = self._read_meta(key, path)
        try:
            size = os.stat(path).st_size
        except FileNotFoundError:
            raise ArrayIntegrityError(key, path, "array file missing (metadata present)") from None
        _check_size(key, path, meta.size, size)
        return meta

    def exists(self, key: str) -> bool:
        """True when the sidecar of ``key`` exists (as listed by :meth:`keys`); no verification."""
        return self._meta_path(validate_key(key)).is_file()

    def delete(self, key: str, *, missing_ok: bool = False) -> None:
        """Remove the array and its sidecar (sidecar first).

        Raises :class:`ArrayNotFoundError` when neither exists, unless ``missing_ok``.
        """
        path = self.path(key)
        removed = False
        for p in (self._meta_path(key), path):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
                removed = True
        if removed:
            fsync_dir(path.parent)
        elif not missing_ok:
            raise ArrayNotFoundError(key, path)

    def keys(self, prefix: str = "") -> list[str]:
        """Sorted keys starting with ``prefix`` (plain string prefix) that have a sidecar."""
        return sorted(k for k, suffix in self._scan(prefix) if suffix == META_SUFFIX)

    def verify_all(self, prefix: str = "") -> VerifyReport:
        """Fully verify every key under ``prefix``, plus array files lacking a sidecar.

        Never raises for damaged arrays; each failure becomes a :class:`VerifyProblem`.
        """
        ok: list[str] = []
        problems: list[VerifyProblem] = []
        for key in sorted({k for k, _ in self._scan(prefix)}):
            message = _verify_message(self, key)
            if message is None:
                ok.append(key)
            else:
                problems.append(VerifyProblem(key, message))
        return VerifyReport(tuple(ok), tuple(problems))

    def total_bytes(self, prefix: str = "") -> int:
        """Total on-disk size in bytes of the ``.npy`` files of :meth:`keys` (sidecars excluded)."""
        total = 0
        for key in self.keys(prefix):
            with contextlib.suppress(FileNotFoundError):
                total += (self.root / (key + ARRAY_SUFFIX)).stat().st_size
        return total

    # ------------------------------------------------------------------ internals
    def _scan(self, prefix: str) -> Iterator[tuple[str, str]]:
        """Yield ``(key, suffix)`` for array and sidecar files whose key starts with prefix."""
        base = self.root / validate_prefix(prefix).rpartition("/")[0]
        for dirpath, dirnames, filenames in os.walk(base):
            dirnames[:] = [d for d in dirnames if not d.startswith(".")]
            rel_dir = Path(dirpath).relative_to(self.root).as_posix()
            for name in filenames:
                for suffix in (META_SUFFIX, ARRAY_SUFFIX):
                    if name.endswith(suffix) and not name.startswith("."):
                        rel = name[: -len(suffix)]
                        key = rel if rel_dir == "." else f"{rel_dir}/{rel}"
                        if key.startswith(prefix):
                            yield key, suffix
                        break

    def _read_meta(self, key: str, path: Path) -> ArrayInfo:
        meta_path = self._meta_path(key)
        try:
            raw = meta_path.read_text(encoding="utf-8")
        except FileNotFoundError:
            if path.exists():
                raise ArrayIntegrityError(key, path, f"missing metadata {meta_path.name}") from None
            raise ArrayNotFoundError(key, path) from None
        try:
            meta: Any = json.loads(raw)
            if meta["format"] != METADATA_FORMAT:
                raise ValueError(f"unsupported format {meta['format']!r}")
            info = ArrayInfo(
                key=key,
                path=path,
                size=int(meta["size"]),
                sha256=str(meta["sha256"]),
                shape=tuple(int(n) for n in meta["shape"]),
                dtype=str(meta["dtype"]),
            )
        except (ValueError, KeyError, TypeError) as exc:
            raise ArrayIntegrityError(key, path, f"unreadable metadata: {exc}") from None
        return info

    def _checked(self, key: str, *, full: bool, load: _Load) -> tuple[ArrayInfo, np.ndarray | None]:
        """Verify (and optionally load); retry when a concurrent writer replaced the pair."""
        path = self.path(key)
        attempt = 0
        while True:
            before = self._identity(key)
            try:
                return self._checked_once(key, path, full=full, load=load)
            except ArrayIntegrityError:
                attempt += 1
                time.sleep(0.01)
                if attempt >= _READ_ATTEMPTS or self._identity(key) == before:
                    raise

    def _identity(self, key: str) -> tuple[tuple[int, int] | None, ...]:
        out: list[tuple[int, int] | None] = []
        for p in (self.root / (key + ARRAY_SUFFIX), self._meta_path(key)):
            try:
                st = p.stat()
                out.append((st.st_ino, st.st_mtime_ns))
            except FileNotFoundError:
                out.append(None)
        return tuple(out)

    def _checked_once(
        self, key: str, path: Path, *, full: bool, load: _Load
    ) -> tuple[ArrayInfo, np.ndarray | None]:
        try:
            f = open(path, "rb")  # noqa: SIM115 - closed below; memmap keeps its own handle
        except FileNotFoundError:
            if self._meta_path(key).exists():
                raise ArrayIntegrityError(
                    key, path, "array file missing (metadata present)"
                ) from None
            raise ArrayNotFoundError(key, path) from None
        with f:
            st = os.fstat(f.fileno())
            meta = self._read_meta(key, path)
            _check_size(key, path, meta.size, st.st_size)
            try:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = np.lib.format.read_array_header_1_0(f)
                else:
                    shape, fortran, dtype = np.lib.format.read_array_header_2_0(f)
            except ValueError as exc:
                raise ArrayIntegrityError(key, path, f"unreadable header: {exc}") from None
            offset = f.tell()
            if tuple(shape) != meta.shape:
                raise ArrayIntegrityError(
                    key, path, f"shape mismatch: metadata {meta.shape}, file {tuple(shape)}"
                )
            if dtype.str != meta.dtype or dtype.hasobject:
                raise ArrayIntegrityError(
                    key, path, f"dtype mismatch: metadata {meta.dtype}, file {dtype.str}"
                )
            ident = _cache_id(path, st)
            with _cache_lock:
                cached = _cache.get(ident)
            if full or cached != meta.sha256:
                sha = _sha256_of(f)
                if sha != meta.sha256:
                    raise ArrayIntegrityError(
                        key, path, f"checksum mismatch: metadata {meta.sha256}, file {sha}"
                    )
                _cache_put(ident, sha)
            if load == "none":
                return meta, None
            if load == "memory":
                f.seek(0)
                return meta, np.load(f, allow_pickle=False)
            order: Literal["C", "F"] = "F" if fortran else "C"
            # Equivalent to np.load(path, mmap_mode="r"), but maps the very file descriptor that
            # was verified, so a concurrent os.replace cannot swap in an unverified file.
            return meta, np.memmap(
                f, dtype=dtype, mode="r", shape=shape, order=order, offset=offset
            )


def _verify_message(store: ArrayStore, key: str) -> str | None:
    """None when ``store.verify(key)`` passes, else the error message (integrity or OS)."""
    try:
        store.verify(key)
    except (ArrayIntegrityError, OSError) as exc:
        return str(exc)
    return None


def verify_array(root: str | Path, key: str) -> str | None:
    """Fully verify one array (SHA-256 recomputed, cache ignored); picklable for process pools.

    Parameters
    ----------
    root : str or Path
        Store root, as for :class:`ArrayStore`.
    key : str
        Array key.

    Returns
    -------
    problem : str or None
        None when the array verifies; otherwise the message :meth:`ArrayStore.verify_all`
        would report for it (integrity problems, a missing array or sidecar, other
        ``OSError``). A bad key or a ``root`` that is not a directory still raises
        ``ValueError``.
    """
    return _verify_message(ArrayStore(root), key)
