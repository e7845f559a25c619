"""A dataset export folder as a streamed, uncompressed POSIX tar archive (``<name>.tar``).

The download of an export (``GET /api/datasets/{id}/download``) is planned first -- the folder is
found, checked and listed, and the archive's exact size is known -- and then streamed in chunks
of at most :data:`CHUNK_BYTES`, so memory does not grow with the size of the files.

Nothing outside the export folder is read: the folder must lie inside the data directory or an
export root, a symbolic link anywhere in it (or the folder itself being one) refuses the whole
download, and every file is opened with ``O_NOFOLLOW``. Members are named
``<dataset name>/<path inside the folder>``; directories come before their contents, entries in
sorted order, so the archive of an unchanged folder is the same bytes every time.
"""

from __future__ import annotations

import os
import stat
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from app.models import Dataset
from app.services.errors import Conflict, NotFound

CHUNK_BYTES = 1024 * 1024
"""Most bytes read from a file (and yielded) at once."""

_BLOCK = tarfile.BLOCKSIZE  # 512
_END = b"\0" * (2 * _BLOCK)  # two zero blocks end a tar archive
MEDIA_TYPE = "application/x-tar"


@dataclass(frozen=True)
class ArchiveMember:
    """One entry: ``relative`` path inside the export folder ('' is the folder itself)."""

    relative: str
    is_dir: bool
    size_bytes: int
    mode: int
    mtime_s: int


@dataclass(frozen=True)
class DatasetArchive:
    """A planned archive of an export folder.

    Attributes
    ----------
    folder : Path
        The export folder (resolved).
    root_name : str
        Top folder of every member: the dataset's name.
    members : tuple of ArchiveMember
        Directories and regular files, in archive order.
    size_bytes : int
        Exact length of :meth:`chunks`'s output, bytes (the ``Content-Length``).
    """

    folder: Path
    root_name: str
    members: tuple[ArchiveMember, ...]
    size_bytes: int

    @property
    def filename(self) -> str:
        """``<dataset name>.tar``."""
        return f"{self.root_name}.tar"

    def chunks(self, chunk_bytes: int = CHUNK_BYTES) -> Iterator[bytes]:
        """The archive's bytes, at most ``max(chunk_bytes, header size)`` at a time.

        Raises :class:`Conflict` when a file changed (size, or turned into a link) since the
        archive was planned: the stream then stops short of :attr:`size_bytes`, so a client
        sees a truncated download rather than a silently different archive.
        """
        if chunk_bytes < 1:
            raise ValueError(f"chunk_bytes must be at least 1, got {chunk_bytes}")
        for member in self.members:
            yield _header(self.root_name, member)
            if member.is_dir:
                continue
            yield from _file_chunks(self.folder, member, chunk_bytes)
            padding = -member.size_bytes % _BLOCK
            if padding:
                yield b"\0" * padding
        yield _END


def _name(root_name: str, member: ArchiveMember) -> str:
    return f"{root_name}/{member.relative}" if member.relative else root_name


def _header(root_name: str, member: ArchiveMember) -> bytes:
    info = tarfile.TarInfo(_name(root_name, member))
    info.type = tarfile.DIRTYPE if member.is_dir else tarfile.REGTYPE
    info.size = 0 if member.is_dir else member.size_bytes
    info.mode = member.mode
    info.mtime = member.mtime_s
    info.uname = info.gname = ""
    return info.tobuf(format=tarfile.PAX_FORMAT, encoding="utf-8", errors="strict")


def _file_chunks(folder: Path, member: ArchiveMember, chunk_bytes: int) -> Iterator[bytes]:
    path = folder / member.relative
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError as exc:
        raise Conflict(f"{member.relative}: cannot be read any more ({exc.strerror})") from exc
    with os.fdopen(fd, "rb") as handle:
        info = os.fstat(handle.fileno())
        if not stat.S_ISREG(info.st_mode) or info.st_size != member.size_bytes:
            raise Conflict(f"{member.relative}: changed while the archive was being sent")
        left = member.size_bytes
        while left > 0:
            block = handle.read(min(chunk_bytes, left))
            if not block:
                raise Conflict(f"{member.relative}: shrank while the archive was being sent")
            left -= len(block)
            yield block


def export_folder(dataset: Dataset, *, data_dir: Path, export_roots: list[Path]) -> Path:
    """The resolved folder of ``dataset``.

    Parameters
    ----------
    dataset : Dataset
        Its ``path`` is relative to ``data_dir`` or absolute (an export root outside it).
    data_dir : Path
        The data directory.
    export_roots : list of Path
        Folders exports may be written into; the folder must lie inside ``data_dir`` or one of
        them.

    Raises
    ------
    NotFound
        The folder is gone (the export was deleted from disk).
    Conflict
        The recorded path is a symbolic link or leads outside the allowed folders.
    """
    recorded = Path(dataset.path)
    folder = recorded if recorded.is_absolute() else data_dir / recorded
    if folder.is_symlink():
        raise Conflict(f"the export folder of dataset {dataset.name!r} is a symbolic link")
    if not folder.is_dir():
        raise NotFound(
            f"the export folder of dataset {dataset.name!r} ({dataset.path}) is gone: it was "
            "deleted from disk; export the dataset again"
        )
    resolved = folder.resolve()
    allowed = [Path(data_dir).resolve(), *(Path(r).resolve() for r in export_roots)]
    if not any(resolved == root or root in resolved.parents for root in allowed):
        raise Conflict(
            f"the export folder of dataset {dataset.name!r} lies outside the data folders"
        )
    return resolved


def _member(folder: Path, relative: str, info: os.stat_result) -> ArchiveMember:
    is_dir = stat.S_ISDIR(info.st_mode)
    if not is_dir and not stat.S_ISREG(info.st_mode):
        kind = "a symbolic link" if stat.S_ISLNK(info.st_mode) else "not a regular file"
        raise Conflict(
            f"the export folder {folder.name} holds {relative!r}, which is {kind}; "
            "refusing to archive it"
        )
    return ArchiveMember(
        relative=relative,
        is_dir=is_dir,
        size_bytes=0 if is_dir else info.st_size,
        mode=stat.S_IMODE(info.st_mode),
        mtime_s=int(info.st_mtime),
    )


def list_members(folder: Path) -> list[ArchiveMember]:
    """Every directory and regular file under ``folder`` (itself first), sorted, links refused.

    Raises :class:`Conflict` naming the first symbolic link, socket, FIFO or device found.
    """
    members = [_member(folder, "", os.lstat(folder))]
    pending = [""]
    while pending:
        current = pending.pop()
        with os.scandir(folder / current if current else folder) as entries:
            names = [entry.name for entry in entries]
        for name in names:
            relative = f"{current}/{name}" if current else name
            member = _member(folder, relative, os.lstat(folder / relative))
            members.append(member)
            if member.is_dir:
                pending.append(relative)
    return sorted(members, key=lambda m: m.relative.split("/") if m.relative else [])


def plan_archive(dataset: Dataset, *, data_dir: Path, export_roots: list[Path]) -> DatasetArchive:
    """Find, check and list the export folder of ``dataset``; see :func:`export_folder`."""
    folder = export_folder(dataset, data_dir=data_dir, export_roots=export_roots)
    members = tuple(list_members(folder))
    size = len(_END)
    for member in members:
        size += len(_header(dataset.name, member))
        size += member.size_bytes + (-member.size_bytes % _BLOCK)
    return DatasetArchive(folder=folder, root_name=dataset.name, members=members, size_bytes=size)
