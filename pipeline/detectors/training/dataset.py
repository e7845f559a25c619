"""Read the project's KITTI exports into :class:`~pipeline.detectors.family.TrainingFrame` rows.

An export (:mod:`pipeline.export.kitti_export`) holds ``training/velodyne/NNNNNN.bin`` (float32 x y
z intensity in our camera frame), ``training/label_2/NNNNNN.txt`` (KITTI boxes in the rectified
camera frame), ``training/calib/NNNNNN.txt``, ``ImageSets/train.txt`` and ``val.txt`` (the split, by
sequence) and ``manifest.json`` (which sequence each id belongs to). Labels become boxes through
:func:`pipeline.geometry.boxes.from_kitti` and trunks through
:meth:`~pipeline.detectors.base.TreeDetection.from_box`; nothing here converts boxes itself.

The *input preparation* of an export is how its velodyne frames were made from dense stereo
frames: the sparsify parameters and the camera. The camera comes from the calibration files; the
sparsify parameters from ``manifest.json``: each sequence entry's ``sparsify`` (manifest version
3, :mod:`pipeline.export.sparsify_record`). All sequences of all exports of one training run must
agree. A sequence that does not record them (null, or a version-2 manifest) was sparsified by the
product's ``frames.sparsify`` job before records existed, whose defaults are the paper's
(``SparsifyConfig()``): that is assumed, and :attr:`InputPreparation.recorded` is False so
callers can say so.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.family import DatasetStats, TrainingFrame
from pipeline.export.manifest import read_manifest
from pipeline.geometry.boxes import from_kitti
from pipeline.io.formats.kitti import read_calib_file, read_label_file, read_velodyne
from pipeline.sparsify import SparsifyConfig

__all__ = [
    "InputPreparation",
    "dataset_stats",
    "load_split",
    "read_input_preparation",
]

Split = Literal["train", "val"]


@dataclass(frozen=True)
class InputPreparation:
    """How an export's sparse frames were made from dense stereo frames.

    Attributes
    ----------
    sparsify : SparsifyConfig
        The virtual lidar of :func:`pipeline.sparsify.sparsify`.
    fx_px, fy_px, cx_px, cy_px : float
        Intrinsics (px) of the rectified left camera (the calibration's ``P2``).
    recorded : bool
        True when every sequence of the exports recorded its sparsify parameters; False when the
        product's defaults were assumed for at least one (module docstring).
    """

    sparsify: SparsifyConfig
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    recorded: bool

    def as_dict(self) -> dict[str, Any]:
        return {
            "sparsify": asdict(self.sparsify), "fx_px": self.fx_px, "fy_px": self.fy_px,
            "cx_px": self.cx_px, "cy_px": self.cy_px, "recorded": self.recorded,
        }  # fmt: skip

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> InputPreparation:
        """Inverse of :meth:`as_dict`; ``ValueError`` for missing or invalid entries."""
        try:
            return cls(
                sparsify=SparsifyConfig(**values["sparsify"]),
                fx_px=float(values["fx_px"]), fy_px=float(values["fy_px"]),
                cx_px=float(values["cx_px"]), cy_px=float(values["cy_px"]),
                recorded=bool(values["recorded"]),
            )  # fmt: skip
        except (KeyError, TypeError) as exc:
            raise ValueError(f"invalid input preparation record: {exc}") from exc


def _check_export(export_dir: Path) -> Path:
    path = Path(export_dir)
    if not path.is_dir():
        raise ValueError(f"export folder {path} does not exist")
    missing = [
        name
        for name in ("manifest.json", "training/velodyne", "training/label_2", "ImageSets")
        if not (path / name).exists()
    ]
    if missing:
        raise ValueError(
            f"{path} is not a KITTI export of this project (missing {', '.join(missing)})"
        )
    return path


def _ids(export_dir: Path, split: Split) -> list[str]:
    path = export_dir / "ImageSets" / f"{split}.txt"
    if not path.is_file():
        raise ValueError(f"{export_dir}: missing ImageSets/{split}.txt")
    ids = [line.strip() for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    bad = [i for i in ids if len(i) != 6 or not i.isdigit()]
    if bad:
        raise ValueError(f"{path}: ids must have six digits, got {bad[:3]}")
    return ids


def _sequence_of_ids(export_dir: Path) -> dict[str, str]:
    manifest = read_manifest(export_dir)
    return {
        f"{i:06d}": s.name for s in manifest.sequences for i in range(s.first_id, s.last_id + 1)
    }


def _read_frame(export_dir: Path, frame_id: str, sequence: str) -> TrainingFrame:
    training = export_dir / "training"
    velodyne = training / "velodyne" / f"{frame_id}.bin"
    label = training / "label_2" / f"{frame_id}.txt"
    for path in (velodyne, label):
        if not path.is_file():
            raise ValueError(
                f"{export_dir}: frame {frame_id} has no {path.relative_to(export_dir)}"
            )
    points = read_velodyne(velodyne)
    if not np.all(np.isfinite(points)):
        raise ValueError(f"{velodyne}: points must be finite")
    trees = tuple(
        TreeDetection.from_box(from_kitti(lab.kitti_box)) for lab in read_label_file(label)
    )
    return TrainingFrame(sequence=sequence, frame_id=frame_id, points=points, trees=trees)


def load_split(export_dirs: Iterable[Path | str], split: Split) -> tuple[TrainingFrame, ...]:
    """Every frame of one split of one or more exports, exports and ids in order.

    Parameters
    ----------
    export_dirs : iterable of path
        Export folders (``out_dir`` of :func:`~pipeline.export.kitti_export.export_kitti`).
    split : {"train", "val"}
        Which ``ImageSets`` list to read.

    Returns
    -------
    tuple of TrainingFrame
        ``sequence`` is the manifest's sequence name, prefixed by the export's position and
        folder name when several exports are read (``"0/exportA/walk1"``) so names stay
        distinct.

    Raises
    ------
    ValueError
        No export given; a folder missing or not an export; an unreadable file (the message names
        it); the split has no frames in any export (``"empty split"``); the split's frames hold no
        labels at all.
    """
    dirs = [Path(d) for d in export_dirs]
    if not dirs:
        raise ValueError("no export folders given")
    frames: list[TrainingFrame] = []
    for k, export_dir in enumerate(dirs):
        path = _check_export(export_dir)
        seq_of = _sequence_of_ids(path)
        for frame_id in _ids(path, split):
            if frame_id not in seq_of:
                raise ValueError(f"{path}: id {frame_id} of {split}.txt is not in manifest.json")
            name = seq_of[frame_id] if len(dirs) == 1 else f"{k}/{path.name}/{seq_of[frame_id]}"
            frames.append(_read_frame(path, frame_id, name))
    where = ", ".join(str(d) for d in dirs)
    if not frames:
        raise ValueError(f"empty split: no {split} frames in {where}")
    if not any(f.trees for f in frames):
        raise ValueError(f"the {split} frames of {where} have no labels at all")
    return tuple(frames)


def _said(where: str, config: SparsifyConfig, recorded: bool) -> str:
    note = "" if recorded else " (not recorded: the default assumed)"
    return f"{where} was sparsified with {asdict(config)}{note}"


def _shared_sparsify(export_dirs: Sequence[Path]) -> tuple[SparsifyConfig, bool]:
    """The one sparsify configuration of every sequence of the exports, and whether all recorded
    it; ``ValueError`` naming two sequences that disagree (an unrecorded one counts as the
    default)."""
    first: tuple[str, SparsifyConfig, bool] | None = None
    recorded_all = True
    for path in export_dirs:
        for seq in read_manifest(path).sequences:
            config = SparsifyConfig() if seq.sparsify is None else seq.sparsify
            recorded_all = recorded_all and seq.sparsify is not None
            where = f"sequence {seq.name!r} of {path}"
            if first is None:
                first = (where, config, seq.sparsify is not None)
            elif config != first[1]:
                raise ValueError(
                    f"{_said(*first)} but {_said(where, config, seq.sparsify is not None)}; train "
                    "one model on sequences sparsified alike (sparsify them again with the same "
                    "parameters and export again)"
                )
    if first is None:
        raise ValueError(f"the manifests of {', '.join(map(str, export_dirs))} list no sequences")
    return first[1], recorded_all


def read_input_preparation(export_dirs: Sequence[Path | str]) -> InputPreparation:
    """The input preparation shared by all ``export_dirs`` (module docstring).

    Raises ``ValueError`` when the exports' sequences disagree on the sparsify parameters or the
    exports on the camera (one model, one input preparation), or an export has no calibration
    file.
    """
    found: list[InputPreparation] = []
    paths = [_check_export(Path(d)) for d in export_dirs]
    if not paths:
        raise ValueError("no export folders given")
    sparsify, recorded = _shared_sparsify(paths)
    for path in paths:
        calibs = sorted((path / "training" / "calib").glob("*.txt"))
        if not calibs:
            raise ValueError(f"{path}: no calibration files in training/calib")
        p2 = read_calib_file(calibs[0]).P2
        found.append(
            InputPreparation(
                sparsify,
                float(p2[0, 0]),
                float(p2[1, 1]),
                float(p2[0, 2]),
                float(p2[1, 2]),
                recorded,
            )
        )
    first = found[0]
    for other, where in zip(found[1:], paths[1:], strict=True):
        if not math.isclose(other.fx_px, first.fx_px):
            raise ValueError(
                f"{where} was prepared with another camera (fx {other.fx_px} px) than "
                f"{paths[0]} (fx {first.fx_px} px); train one model on exports of one camera"
            )
    return first


def dataset_stats(frames: Sequence[TrainingFrame]) -> DatasetStats:
    """Mean trunk size of the frames' labels (the training split's, for anchors)."""
    trees = [t for f in frames for t in f.trees]
    if not trees:
        raise ValueError("no labels to compute dataset statistics from")
    return DatasetStats(
        frames=len(frames),
        trees=len(trees),
        mean_diameter_m=float(np.mean([t.diameter_m for t in trees])),
        mean_height_m=float(np.mean([t.height_m for t in trees])),
        mean_z_bottom_m=float(np.mean([t.z_bottom_m for t in trees])),
    )
