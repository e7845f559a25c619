"""Export labelled sparse frames as a KITTI-style object-detection dataset (PointRCNN's input).

Layout of ``out_dir``::

    training/velodyne/NNNNNN.bin   sparse frame, float32 x y z intensity, our camera frame
                                   (x forward, y left, z up = KITTI's velodyne axes)
    training/label_2/NNNNNN.txt    one line per box, pipeline.io.formats.kitti.label_from_box (ry = 0:
                                   an upright trunk has no heading)
    training/calib/NNNNNN.txt      pipeline.io.formats.kitti.calib_from_intrinsics of the sequence
    training/image_2/NNNNNN.png    every frame: a copy of the left image when the sequence has
                                   one (its size must be the calibration's), else a depth
                                   rendering of the scan (pipeline.export.render)
    ImageSets/train.txt, val.txt   6-digit ids, sorted, one per line
    ImageSets/test.txt             empty (no testing/ split): OpenPCDet's create_kitti_infos
                                   reads it
    manifest.json                  parameters, per-sequence counts, id ranges and sparsify
                                   parameters (pipeline.export.sparsify_record), totals

Which boxes become label lines (the rule, recorded in the manifest's ``conventions``): a box whose
2-D projection misses the image is dropped (``dropped_labels``); so is a box that holds no point of
the frame's velodyne file, the scan the detector is trained on (``empty_labels``: a tree seen in
the dense frame whose points all fell between the sparse scan's lines). Label files hold only
boxes with points.

Ids run ``000000, 000001, ...`` over the sequences in the given order, frames in the given order.
The export is deterministic (same inputs, same bytes: no timestamps, sorted JSON keys) and atomic:
everything is written into a hidden sibling ``.<name>.tmp-<random>`` directory that is renamed to
``out_dir`` at the end and removed on any error.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from pipeline.executor import Executor, ProgressCallback, SerialExecutor
from pipeline.export.manifest import (
    MANIFEST_VERSION,
    ExportConfig,
    ExportManifest,
    SequenceSummary,
    is_name,
    read_manifest,
    val_sequence_names,
)
from pipeline.export.render import png_size, render_depth_png
from pipeline.io.formats.kitti import (
    calib_from_intrinsics,
    label_from_box,
    write_calib_file,
    write_label_file,
    write_velodyne,
)
from pipeline.io.sequence.records import Calibration
from pipeline.labels import FrameLabel
from pipeline.sparsify import SparsifyConfig
from pipeline.store.arraystore import ArrayStore
from pipeline.store.atomic import fsync_dir, sync_tree, write_atomic
from pipeline.store.fence import check_fence
from pipeline.store.layout import MAX_FRAME_INDEX, frame_key

__all__ = [
    "MANIFEST_VERSION",
    "ExportConfig",
    "ExportManifest",
    "ExportSequence",
    "SequenceSummary",
    "export_kitti",
    "read_manifest",
]


@dataclass(frozen=True)
class ExportSequence:
    """One recorded sequence to export.

    Parameters
    ----------
    name : str
        Unique name (no whitespace), e.g. the sequence's name in the app.
    store_root : Path
        Root of the sequence's :class:`~pipeline.store.arraystore.ArrayStore`; must hold
        ``sparse/NNNNNN.points`` for every exported frame (sparsify first).
    calibration : Calibration
        Rectified left-camera intrinsics (px), image size (px) and stereo baseline (m).
    frame_indices : tuple of int
        Store frame indices to export, at least one, distinct, in output order.
    labels : tuple of tuple of FrameLabel
        Per exported frame (same order as ``frame_indices``) its boxes in the camera frame.
    image_paths : tuple of (Path or None), or None, default=None
        Per exported frame its left image (PNG of the calibration's size), copied to
        ``image_2``; None for none (a depth rendering of the scan is written instead).
    sparsify : SparsifyConfig or None, default=None
        The parameters the sequence's sparse frames were made with (the store's record,
        :func:`~pipeline.export.sparsify_record.read_sparsify_record`), written to the manifest's
        sequence entry; None when not recorded (the entry's ``sparsify`` is null).
    """

    name: str
    store_root: Path
    calibration: Calibration
    frame_indices: tuple[int, ...]
    labels: tuple[tuple[FrameLabel, ...], ...]
    image_paths: tuple[Path | None, ...] | None = None
    sparsify: SparsifyConfig | None = None

    def __post_init__(self) -> None:
        if not is_name(self.name):
            raise ValueError(f"sequence name must be non-empty without spaces, got {self.name!r}")
        if not isinstance(self.calibration, Calibration):
            raise ValueError(f"{self.name}: calibration must be a Calibration")
        if self.sparsify is not None and not isinstance(self.sparsify, SparsifyConfig):
            raise ValueError(f"{self.name}: sparsify must be a SparsifyConfig or None")
        indices = tuple(self.frame_indices)
        if not indices or len(set(indices)) != len(indices):
            raise ValueError(f"{self.name}: frame_indices must be distinct and non-empty")
        for i in indices:
            frame_key("sparse", i, "points")  # validates the index
        labels = tuple(tuple(frame) for frame in self.labels)
        if len(labels) != len(indices):
            raise ValueError(
                f"{self.name}: {len(labels)} label tuples for {len(indices)} frame indices"
            )
        if not all(isinstance(lab, FrameLabel) for frame in labels for lab in frame):
            raise ValueError(f"{self.name}: labels must be FrameLabel instances")
        images = None
        if self.image_paths is not None:
            images = tuple(None if p is None else Path(p) for p in self.image_paths)
            if len(images) != len(indices):
                raise ValueError(
                    f"{self.name}: {len(images)} image paths for {len(indices)} frame indices"
                )
            if any(p is not None and p.suffix.lower() != ".png" for p in images):
                raise ValueError(f"{self.name}: image_2 holds PNG images; got another suffix")
        object.__setattr__(self, "store_root", Path(self.store_root))
        object.__setattr__(self, "frame_indices", tuple(int(i) for i in indices))
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "image_paths", images)


@dataclass(frozen=True)
class _FrameJob:
    sequence: str
    store_root: Path
    source_index: int
    out_id: int
    labels: tuple[FrameLabel, ...]
    calibration: Calibration
    image_path: Path | None
    training_dir: Path
    class_name: str


def _export_frame(job: _FrameJob) -> tuple[int, int, int, int]:
    """Write one frame's files; returns ``(labels written, dropped off the image, dropped
    without a point in the scan, images rendered)``."""
    where = f"sequence {job.sequence!r} frame {job.source_index}"
    key = frame_key("sparse", job.source_index, "points")
    try:
        sparse = ArrayStore(job.store_root).read(key, mmap=False)
    except (OSError, ValueError) as exc:  # ArrayNotFoundError is an OSError
        raise ValueError(f"{where}: cannot read sparse frame {key}: {exc}") from exc
    if sparse.ndim != 2 or sparse.shape[1] != 4:
        raise ValueError(f"{where}: sparse frame must have shape (N, 4), got {sparse.shape}")
    name = f"{job.out_id:06d}"
    out = job.training_dir
    try:
        write_velodyne(out / "velodyne" / f"{name}.bin", sparse, durable=False)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    c = job.calibration
    calib = calib_from_intrinsics(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m)
    image_wh = (c.image_width_px, c.image_height_px)
    lines = [
        label_from_box(f.box, calib, image_wh, job.class_name, upright=True) for f in job.labels
    ]
    xyz = np.asarray(sparse[:, :3], dtype=np.float64)  # what Box3D.contains tests
    in_image = [(f, line) for f, line in zip(job.labels, lines, strict=True) if line is not None]
    kept = [line for f, line in in_image if np.any(f.box.contains(xyz))]
    write_label_file(out / "label_2" / f"{name}.txt", kept, durable=False)
    write_calib_file(out / "calib" / f"{name}.txt", calib, durable=False)
    image = out / "image_2" / f"{name}.png"
    if job.image_path is not None:
        shutil.copyfile(job.image_path, image)
    else:
        write_atomic(image, render_depth_png(sparse, c), durable=False)
    rendered = int(job.image_path is None)
    return len(kept), len(lines) - len(in_image), len(in_image) - len(kept), rendered


def _check_inputs(sequences: Sequence[ExportSequence]) -> None:
    names = [s.name for s in sequences]
    if not sequences:
        raise ValueError("nothing to export: no sequences")
    if len(set(names)) != len(names):
        raise ValueError(f"sequence names must be distinct, got {names}")
    total = sum(len(s.frame_indices) for s in sequences)
    if total > MAX_FRAME_INDEX + 1:
        raise ValueError(f"{total} frames exceed the {MAX_FRAME_INDEX + 1} six-digit ids")
    for s in sequences:
        store = ArrayStore(s.store_root)
        for i in s.frame_indices:
            key = frame_key("sparse", i, "points")
            if not store.exists(key):
                raise ValueError(
                    f"sequence {s.name!r} frame {i}: sparse frame {key} is missing in "
                    f"{s.store_root}; sparsify the sequence before exporting"
                )
        expected = (s.calibration.image_width_px, s.calibration.image_height_px)
        for p in s.image_paths or ():
            if p is not None and not p.is_file():
                raise ValueError(f"sequence {s.name!r}: image {p} does not exist")
            if p is not None and (size := png_size(p)) != expected:
                raise ValueError(
                    f"sequence {s.name!r}: image {p} is {size[0]} x {size[1]} px, the "
                    f"calibration's image is {expected[0]} x {expected[1]} px"
                )


def _plan(sequences: Sequence[ExportSequence], training: Path, class_name: str) -> list[_FrameJob]:
    """One job per frame, ids in sequence order; creates the always-present folders."""
    for sub in ("velodyne", "label_2", "calib", "image_2"):
        (training / sub).mkdir(parents=True)
    jobs: list[_FrameJob] = []
    for s in sequences:
        images = s.image_paths or (None,) * len(s.frame_indices)
        for i, labels, image in zip(s.frame_indices, s.labels, images, strict=True):
            job = _FrameJob(
                s.name, s.store_root, i, len(jobs), labels, s.calibration, image, training,
                class_name,
            )  # fmt: skip
            jobs.append(job)
    return jobs


def _summaries(
    sequences: Sequence[ExportSequence], counts: npt.NDArray[np.int64], val: set[str]
) -> tuple[SequenceSummary, ...]:
    """Per sequence its id range and counts; ``counts`` is (frames, 4) as from
    :func:`_export_frame`."""
    out, first = [], 0
    for seq in sequences:
        n = len(seq.frame_indices)
        written, dropped, empty, rendered = (int(v) for v in counts[first : first + n].sum(0))
        n_images = sum(p is not None for p in seq.image_paths or ())
        split: Literal["train", "val"] = "val" if seq.name in val else "train"
        out.append(
            SequenceSummary(
                seq.name,
                split,
                first,
                n,
                written,
                dropped,
                n_images,
                seq.frame_indices,
                n_empty=empty,
                n_rendered=rendered,
                sparsify=seq.sparsify,
            )
        )
        first += n
    return tuple(out)


def export_kitti(
    sequences: Sequence[ExportSequence],
    out_dir: Path,
    config: ExportConfig | None = None,
    *,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
) -> ExportManifest:
    """Write a KITTI-style dataset of the sequences' sparse frames and labels into ``out_dir``.

    Parameters
    ----------
    sequences : sequence of ExportSequence
        At least one, distinct names; ids are assigned in this order.
    out_dir : Path
        Target directory; must not exist or be empty. Its parent is created if needed.
    config : ExportConfig, default=ExportConfig()
    executor : Executor, default=SerialExecutor()
        Runs the per-frame writes (frame-parallel).
    on_progress : callable of (done, total), optional
        Called after each frame (see :class:`~pipeline.executor.Executor`).

    Returns
    -------
    ExportManifest
        What ``manifest.json`` says, with ``path=out_dir``.

    Raises
    ------
    ValueError
        ``out_dir`` exists and is not an empty directory; a sparse frame or image is missing or
        unreadable (the message names the sequence and frame); invalid split settings. Nothing
        is left behind on error.
    """
    config = ExportConfig() if config is None else config
    out_dir = Path(out_dir).absolute()
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ValueError(f"export directory {out_dir} exists and is not empty")
    _check_inputs(sequences)
    val = val_sequence_names([s.name for s in sequences], config)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.parent / f".{out_dir.name}.tmp-{secrets.token_hex(8)}"
    tmp.mkdir()
    try:
        jobs = _plan(sequences, tmp / "training", config.class_name)
        runner = SerialExecutor() if executor is None else executor
        counts = np.array(runner.map(_export_frame, jobs, on_progress=on_progress), dtype=np.int64)
        counts = counts.reshape(-1, 4)
        manifest = ExportManifest(out_dir, config, _summaries(sequences, counts, val))
        (tmp / "ImageSets").mkdir()
        for part in ("train", "val"):
            ids = "".join(f"{i:06d}\n" for i in manifest.ids(part))
            (tmp / "ImageSets" / f"{part}.txt").write_text(ids, encoding="utf-8")
        (tmp / "ImageSets" / "test.txt").write_text("", encoding="utf-8")
        text = json.dumps(manifest.to_json(), sort_keys=True, indent=2) + "\n"
        (tmp / "manifest.json").write_text(text, encoding="utf-8")
        # The staged files were written without per-file fsyncs: one flush makes the whole tree
        # durable before the rename publishes it.
        sync_tree(tmp)
        check_fence()
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    fsync_dir(out_dir.parent)
    return manifest
