"""Open a recording as a :class:`~pipeline.ingest.source.SequenceSource`, detecting its format."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from pipeline.ingest.source import Calibration, Frame, SequenceSource
from pipeline.io.sequence_folder import (
    CALIBRATION_FILE,
    POINTCLOUD_DIR,
    SequenceFolder,
    read_sequence_folder,
)

FORMATS = ("folder",)


@dataclass(frozen=True, eq=False)
class FolderSource:
    """The sequence folder format (``calibration.yaml``, ``poses.txt``, ``pointcloud/``)."""

    folder: SequenceFolder
    format: str = "folder"

    @property
    def root(self) -> Path:
        return self.folder.root

    @property
    def calibration(self) -> Calibration | None:
        return self.folder.calibration

    @property
    def timestamps_s(self) -> npt.NDArray[np.float64]:
        return self.folder.timestamps_s

    @property
    def poses(self) -> npt.NDArray[np.float64]:
        return self.folder.poses

    def __len__(self) -> int:
        return len(self.folder)

    def load_frame(self, index: int) -> Frame:
        path = self.folder.frame_paths[index]
        resolved_root = self.folder.root.resolve()
        if resolved_root not in path.resolve().parents:
            raise ValueError(f"{path}: resolves outside the sequence folder {resolved_root}")
        return self.folder.load_frame(index)


def detect_format(path: Path) -> str:
    """The format of ``path`` (see :data:`FORMATS`); ``ValueError`` when none matches."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file or directory")
    if p.is_dir() and (p / CALIBRATION_FILE).is_file() and (p / POINTCLOUD_DIR).is_dir():
        return "folder"
    raise ValueError(
        f"{p}: unknown recording format (expected a sequence folder with {CALIBRATION_FILE} and "
        f"{POINTCLOUD_DIR}/; supported: {', '.join(FORMATS)})"
    )


def open_source(path: Path, fmt: str = "auto") -> SequenceSource:
    """Open ``path`` in format ``fmt`` (``"auto"`` detects it).

    Raises
    ------
    ValueError
        Unknown format or malformed recording, naming the file and the problem.
    """
    p = Path(path)
    chosen = detect_format(p) if fmt == "auto" else fmt
    if chosen not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; supported: auto, {', '.join(FORMATS)}")
    if chosen == "folder":
        return FolderSource(read_sequence_folder(p))
    raise ValueError(f"format {chosen!r} cannot be opened")  # pragma: no cover
