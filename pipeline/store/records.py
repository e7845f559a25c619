"""Errors and result records of :class:`~pipeline.store.arraystore.ArrayStore`.

Re-exported by :mod:`pipeline.store.arraystore` and :mod:`pipeline.io`; see ``docs/storage.md``.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "ArrayInfo",
    "ArrayIntegrityError",
    "ArrayNotFoundError",
    "VerifyProblem",
    "VerifyReport",
]


class ArrayIntegrityError(ValueError):
    """An array file and its sidecar disagree, or one of them is missing or unreadable.

    The message is ``"<path>: <problem>"``; ``key``, ``path`` and ``problem`` are attributes.
    """

    def __init__(self, key: str, path: Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.key, self.path, self.problem = key, path, problem

    def __reduce__(self) -> tuple[type[ArrayIntegrityError], tuple[str, Path, str]]:
        # Rebuilt from the constructor's arguments, so that it crosses a process pool intact.
        return (type(self), (self.key, self.path, self.problem))


class ArrayNotFoundError(FileNotFoundError):
    """Neither the array nor its sidecar exists. Subclass of :class:`FileNotFoundError`."""

    def __init__(self, key: str, path: Path) -> None:
        super().__init__(errno.ENOENT, f"array {key!r} not found", str(path))
        self.key = key

    def __reduce__(self) -> tuple[type[ArrayNotFoundError], tuple[str, Path]]:
        # OSError pickles its (errno, strerror, filename) args, which this __init__ does not take.
        return (type(self), (self.key, Path(self.filename)))


@dataclass(frozen=True)
class ArrayInfo:
    """What the sidecar says about one stored array.

    Attributes
    ----------
    key : str
        Store key, e.g. ``"frames/000012.points"``.
    path : Path
        Absolute path of the ``.npy`` file.
    size : int
        Size of the ``.npy`` file in bytes (header included).
    sha256 : str
        Hex SHA-256 of the whole ``.npy`` file.
    shape : tuple of int
        Array shape.
    dtype : str
        Array-protocol type string, e.g. ``"<f4"``, ``"|u1"``, ``"|b1"``.
    """

    key: str
    path: Path
    size: int
    sha256: str
    shape: tuple[int, ...]
    dtype: str


@dataclass(frozen=True)
class VerifyProblem:
    """One key that failed :meth:`~pipeline.store.arraystore.ArrayStore.verify_all`.

    ``message`` is the error message, as ``str(exc)`` of the integrity or OS error.
    """

    key: str
    message: str


@dataclass(frozen=True)
class VerifyReport:
    """Result of :meth:`~pipeline.store.arraystore.ArrayStore.verify_all`.

    ``ok`` holds the sorted keys that verified, ``problems`` the sorted failures.
    """

    ok: tuple[str, ...]
    problems: tuple[VerifyProblem, ...]

    @property
    def passed(self) -> bool:
        """True when no problem was found."""
        return not self.problems
