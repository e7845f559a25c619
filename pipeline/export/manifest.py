"""The export's settings and its ``manifest.json``: split, class name, per-sequence counts.

:class:`ExportConfig` says how :func:`~pipeline.export.kitti_export.export_kitti` splits and labels
frames; :class:`ExportManifest` is what ``manifest.json`` holds (no timestamps, no absolute paths,
so the same inputs give the same bytes) and :func:`read_manifest` reads it back.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pipeline.export.sparsify_record import sparsify_from_json, sparsify_to_json
from pipeline.sparsify import SparsifyConfig

__all__ = [
    "CONVENTIONS",
    "MANIFEST_VERSION",
    "ExportConfig",
    "ExportManifest",
    "SequenceSummary",
    "is_name",
    "read_manifest",
    "val_sequence_names",
]

#: Version 2: ``ry = 0`` on every box, boxes standing on the ground, labels only with points in
#: the exported scan (``empty_labels``), ``image_2`` for every frame (``rendered_images``), the
#: ``conventions`` entry. Version 3: every sequence entry has ``sparsify``, the
#: :class:`~pipeline.sparsify.SparsifyConfig` its scans were made with, or null when the sequence
#: did not record one. :func:`read_manifest` reads versions 2 (``sparsify`` None) and 3.
MANIFEST_VERSION = 3
_READABLE_VERSIONS = (2, 3)

#: How the labels are written, recorded in every manifest (``conventions``).
CONVENTIONS: dict[str, str] = {
    "heading": (
        "ry = 0 on every box: a tree trunk is an upright cylinder and has no heading; l is the "
        "box's extent along KITTI x (camera right), w along KITTI z (forward), h vertical"
    ),
    "box": (
        "axis-aligned in the frame's camera frame: its x-y footprint is that of the tree's "
        "cluster of the global map moved into the frame with the frame's pose"
    ),
    "box_bottom": (
        "the ground height under the tree (the clustering run's ground model, plane or terrain, "
        "at the trunk centre), not the lowest point of the cluster"
    ),
    "box_top": (
        "the highest point of the frame inside the tree's column from 0.2 m above the ground to "
        "the top of the cluster: the top of the tree as that frame sees it"
    ),
    "visibility": (
        "a box whose 2-D projection misses the image is dropped (dropped_labels); a box with no "
        "point of the frame's velodyne file (the exported, possibly sparsified scan) is dropped "
        "(empty_labels)"
    ),
    "image_2": (
        "every frame: the recording's left image, else a depth rendering of the velodyne scan "
        "projected with P2 at the calibrated size (rendered_images)"
    ),
}
_SPLITS = ("by_sequence", "all_train")


def is_name(value: object) -> bool:
    """True for a non-empty str without whitespace (sequence and class names)."""
    return isinstance(value, str) and bool(value) and not any(c.isspace() for c in value)


@dataclass(frozen=True)
class ExportConfig:
    """How frames are split and labelled.

    Parameters
    ----------
    split : {"by_sequence", "all_train"}, default="by_sequence"
        ``"by_sequence"`` puts whole sequences into ``val`` (consecutive frames of one walk are
        near-duplicates, so a random frame split would leak): ``val_sequences`` if given, else
        the last ``ceil(val_fraction * n)`` of the n sequences in name order, at most ``n - 1``
        (with a single sequence everything is ``train`` and ``val`` is empty). ``"all_train"``
        puts every frame into ``train``.
    val_sequences : tuple of str, default=()
        Names of the validation sequences (``"by_sequence"`` only).
    val_fraction : float, default=0.2
        Fraction of sequences for validation when ``val_sequences`` is empty, in [0, 1).
    class_name : str, default="Tree"
        KITTI ``type`` of every label.
    software_version : str, default=""
        Recorded in the manifest.
    """

    split: Literal["by_sequence", "all_train"] = "by_sequence"
    val_sequences: tuple[str, ...] = ()
    val_fraction: float = 0.2
    class_name: str = "Tree"
    software_version: str = ""

    def __post_init__(self) -> None:
        if self.split not in _SPLITS:
            raise ValueError(f"split must be one of {_SPLITS}, got {self.split!r}")
        val = tuple(self.val_sequences)
        if len(set(val)) != len(val) or not all(isinstance(v, str) for v in val):
            raise ValueError(f"val_sequences must be distinct names, got {val}")
        if val and self.split == "all_train":
            raise ValueError("val_sequences needs split='by_sequence'")
        if not (isinstance(self.val_fraction, int | float) and 0 <= self.val_fraction < 1):
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if not is_name(self.class_name):
            raise ValueError(f"class_name must be non-empty without spaces: {self.class_name!r}")
        if not isinstance(self.software_version, str):
            raise ValueError("software_version must be a str")
        object.__setattr__(self, "val_sequences", val)


@dataclass(frozen=True)
class SequenceSummary:
    """What one sequence contributed: ids ``first_id .. last_id``, ``n_labels`` label lines,
    ``n_dropped`` boxes whose 2-D projection misses the image, ``n_images`` ``image_2`` copies
    of the recording's images, ``n_empty`` boxes dropped for holding no point of the exported
    scan, ``n_rendered`` rendered ``image_2`` images, ``sparsify`` the parameters its scans were
    sparsified with (None: not recorded)."""

    name: str
    split: Literal["train", "val"]
    first_id: int
    n_frames: int
    n_labels: int
    n_dropped: int
    n_images: int
    source_frames: tuple[int, ...]
    n_empty: int = 0
    n_rendered: int = 0
    sparsify: SparsifyConfig | None = None

    @property
    def last_id(self) -> int:
        return self.first_id + self.n_frames - 1

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name, "split": self.split, "frames": self.n_frames,
            "labels": self.n_labels, "dropped_labels": self.n_dropped, "images": self.n_images,
            "empty_labels": self.n_empty, "rendered_images": self.n_rendered,
            "first_id": f"{self.first_id:06d}", "last_id": f"{self.last_id:06d}",
            "source_frames": list(self.source_frames),
            "sparsify": None if self.sparsify is None else sparsify_to_json(self.sparsify),
        }  # fmt: skip

    @classmethod
    def from_json(cls, d: dict[str, Any], *, version: int = MANIFEST_VERSION) -> SequenceSummary:
        """Read a sequence entry; version 3 requires ``sparsify`` (an object or null)."""
        record = d["sparsify"] if version >= 3 else None
        where = f"sequence {d['name']!r}"
        sparsify = None if record is None else sparsify_from_json(record, where=where)
        return cls(
            name=d["name"], split=d["split"], first_id=int(d["first_id"]), n_frames=d["frames"],
            n_labels=d["labels"], n_dropped=d["dropped_labels"], n_images=d["images"],
            source_frames=tuple(d["source_frames"]), n_empty=d["empty_labels"],
            n_rendered=d["rendered_images"], sparsify=sparsify,
        )  # fmt: skip


@dataclass(frozen=True)
class ExportManifest:
    """The contents of ``manifest.json``; ``path`` is the dataset directory."""

    path: Path
    config: ExportConfig
    sequences: tuple[SequenceSummary, ...]

    def ids(self, split: Literal["train", "val"]) -> tuple[int, ...]:
        """Sorted output ids of one split."""
        chosen = [s for s in self.sequences if s.split == split]
        return tuple(i for s in chosen for i in range(s.first_id, s.last_id + 1))

    def totals(self) -> dict[str, int]:
        """Frames, labels, dropped and empty labels, copied and rendered images, train and val
        frames over all sequences."""
        seqs = self.sequences
        return {
            "frames": sum(s.n_frames for s in seqs), "labels": sum(s.n_labels for s in seqs),
            "dropped_labels": sum(s.n_dropped for s in seqs),
            "empty_labels": sum(s.n_empty for s in seqs),
            "images": sum(s.n_images for s in seqs),
            "rendered_images": sum(s.n_rendered for s in seqs),
            "train_frames": len(self.ids("train")), "val_frames": len(self.ids("val")),
        }  # fmt: skip

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``manifest.json`` (no timestamps, no absolute paths)."""
        c = self.config
        parameters = {
            "split": c.split, "val_sequences": list(c.val_sequences),
            "val_fraction": c.val_fraction, "class_name": c.class_name,
        }  # fmt: skip
        return {
            "format": "kitti_object", "manifest_version": MANIFEST_VERSION,
            "software_version": c.software_version, "parameters": parameters,
            "conventions": dict(CONVENTIONS),
            "sequences": [s.to_json() for s in self.sequences], "totals": self.totals(),
        }  # fmt: skip


def read_manifest(out_dir: Path) -> ExportManifest:
    """Read ``out_dir/manifest.json`` (version 2 or 3) back into an :class:`ExportManifest`."""
    path = Path(out_dir) / "manifest.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        version = data["manifest_version"]
        if isinstance(version, bool) or version not in _READABLE_VERSIONS:
            raise ValueError(f"unsupported manifest_version {version!r}")
        p = data["parameters"]
        config = ExportConfig(
            split=p["split"], val_sequences=tuple(p["val_sequences"]),
            val_fraction=p["val_fraction"], class_name=p["class_name"],
            software_version=data["software_version"],
        )  # fmt: skip
        sequences = tuple(SequenceSummary.from_json(s, version=version) for s in data["sequences"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a readable export manifest: {exc}") from exc
    return ExportManifest(Path(out_dir), config, sequences)


def val_sequence_names(names: Sequence[str], config: ExportConfig) -> set[str]:
    """The names of ``names`` that go to ``val`` under ``config`` (see :class:`ExportConfig`).

    Raises ``ValueError`` when an explicit ``val_sequences`` name is not in ``names``.
    """
    if config.split == "all_train":
        return set()
    if config.val_sequences:
        unknown = sorted(set(config.val_sequences) - set(names))
        if unknown:
            raise ValueError(f"val_sequences {unknown} are not among the exported sequences")
        return set(config.val_sequences)
    n = len(names)
    count = min(math.ceil(config.val_fraction * n - 1e-9), n - 1) if n > 1 else 0
    return set(sorted(names)[n - count :]) if count > 0 else set()
