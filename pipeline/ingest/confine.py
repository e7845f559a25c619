"""Every file of a recording must resolve inside a given root (no symbolic link leads out of it)."""

from __future__ import annotations

import os
from pathlib import Path

MAX_ENTRIES = 1_000_000
"""Most files and folders a recording may hold (the walk stops with an error beyond)."""


def _inside(path: Path, root: Path) -> bool:
    return path == root or root in path.parents


def check_confined(path: Path, root: Path, *, what: str = "the folder") -> None:
    """Refuse a recording of which any file or folder resolves outside ``root``.

    ``path`` is a recording folder (walked without following links; every symbolic link is
    resolved and must land inside ``root``) or a single recording file. Messages name the link,
    never its target or any file's contents.

    Parameters
    ----------
    path : Path
        The recording (folder or file).
    root : Path
        The folder everything must resolve into (an import folder, or the recording itself).
    what : str, default="the folder"
        How messages call ``root`` (e.g. ``"the import folder"``).

    Raises
    ------
    ValueError
        Naming the first offending path.
    """
    base = Path(root).resolve()
    given = Path(path)
    if "\x00" in str(given):
        raise ValueError("recording path contains a NUL byte")
    if not _inside(given.resolve(), base):
        raise ValueError(f"{given}: resolves outside {what} {base}")
    if not given.is_dir():
        return
    seen = 0
    visited: set[Path] = set()
    stack = [given]
    while stack:  # symbolic links to folders inside the root are followed once each
        top = stack.pop()
        real = top.resolve()
        if real in visited:
            continue
        visited.add(real)
        for folder, dirs, files in os.walk(top, followlinks=False):
            for name in (*dirs, *files):
                seen += 1
                if seen > MAX_ENTRIES:
                    raise ValueError(f"{given}: more than {MAX_ENTRIES} files and folders")
                entry = Path(folder) / name
                if not entry.is_symlink():
                    continue
                if not _inside(entry.resolve(), base):
                    raise ValueError(f"{entry}: symbolic link resolves outside {what} {base}")
                if entry.is_dir():
                    stack.append(entry)
