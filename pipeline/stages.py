"""The pipeline's stages, declared once: what each reads and writes, its configuration, its function.

The order is data (OpenPCDet's ``module_topology`` is the model): :data:`STAGES` lists the stages in
the order a recording goes through them, each naming the artefacts it reads (``inputs``) and writes
(``outputs``), its frozen configuration class and the pure function that does the work, by import
path (``"package.module:name"``) so that reading the declaration imports neither SciPy, Open3D nor
PyTorch. The app derives its job kinds and command-line commands from it
(:func:`app.services.stage_jobs.stage_job_kinds`, :func:`app.cli.stage_cmd.add_stage_commands`);
the evaluation runner (:func:`pipeline.evaluation.pipeline_run.run_pipeline`) calls the stages'
functions through it.

Adding a stage (the tracker, a toy) is one :class:`Stage` in :data:`STAGES` plus its function.
A stage the app has no dedicated service for runs on a sequence's array store: its function takes
``(inputs, config)``, ``inputs`` a mapping from each input artefact to its array, and returns a
mapping from each output artefact to an array, stored under
:func:`pipeline.store.layout.stage_output_key`; ``docs/adr/0009-stages-and-schemas.md`` shows one.

Example
-------
>>> [s.name for s in STAGES][:4]
['ingest', 'fuse', 'ground', 'cluster']
>>> stage_named("fuse").outputs
('map',)
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ARTEFACTS",
    "SOURCES",
    "STAGES",
    "Stage",
    "check_order",
    "resolve",
    "stage_named",
]

ARTEFACTS: Mapping[str, str] = {
    "recording": "a recording on disk (sequence folder, stereo pairs, depth images, point files, ROS bag)",
    "frames": "the sequence's stored camera-frame point clouds (and colours)",
    "poses": "camera-to-world pose of every frame",
    "map": "the global map: fused world-frame points",
    "ground": "the map's ground model (plane or terrain) and ground mask",
    "clusters": "a clustering run: per-point cluster ids and one box per tree candidate",
    "tree_map": "trees of a tracking run: id, x, y, diameter",
    "reviewed_clusters": "a clustering run with the reviewers' decisions",
    "labels": "per-frame boxes of the accepted trees",
    "sparse_frames": "frames sparsified to pseudo-lidar scan lines",
    "dataset": "a KITTI-style training set",
    "model": "a trained detector checkpoint",
    "detections": "per-frame tree detections of a detector",
    "tracks": "per-frame tracks and the tree map",
    "report": "range-binned detection and tracking metrics",
}
"""Every artefact a stage may read or write, with what it is."""

SOURCES: tuple[str, ...] = ("recording", "reviewed_clusters")
"""Artefacts that come from outside the pipeline: the recording, and the reviewers' decisions on a
clustering run (people make them in the review view; no stage writes them)."""

_NAME = re.compile(r"^[a-z][a-z0-9]*(-[a-z0-9]+)*$")
_ARTEFACT = re.compile(r"^[a-z][a-z0-9_]*$")
_PATH = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


@dataclass(frozen=True)
class Stage:
    """One stage of the pipeline.

    Parameters
    ----------
    name : str
        Lower-case, dash-separated (``"seed-review"``); also the command-line command unless
        ``command`` says otherwise.
    inputs, outputs : tuple of str
        Artefacts read and written, snake_case (the built-in ones are described in
        :data:`ARTEFACTS`).
    config : str or None
        ``"module:Class"`` of the stage's frozen configuration dataclass; None when the stage has
        no parameters of its own (``detect``: the model's checkpoint holds them).
    function : str
        ``"module:function"`` doing the work.
    description : str
        One sentence: what the stage does (the job kind's and the command's help).
    job_kind : str or None
        Name of the job kind that runs it (``"map.fuse"``); None: not a job of its own (``ground``
        runs inside ``cluster``).
    command : str or None
        Command-line command that runs it; ``""`` (the default) means ``name``, None none.
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    config: str | None
    function: str
    description: str
    job_kind: str | None = None
    command: str | None = ""

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"stage name {self.name!r} must be lower-case words joined by '-'")
        for what, names in (("input", self.inputs), ("output", self.outputs)):
            bad = [n for n in names if not _ARTEFACT.match(n)]
            if bad:
                raise ValueError(f"stage {self.name!r}: {what} name(s) {bad} must be snake_case")
        if not self.outputs:
            raise ValueError(f"stage {self.name!r} must write at least one artefact")
        for what, path in (("config", self.config), ("function", self.function)):
            if path is not None and not _PATH.match(path):
                raise ValueError(f"stage {self.name!r}: {what} {path!r} is not 'module:name'")
        if not self.description.strip():
            raise ValueError(f"stage {self.name!r} needs a description")

    @property
    def command_name(self) -> str | None:
        """The command-line command that runs the stage, or None."""
        return self.name if self.command == "" else self.command

    def config_class(self) -> type[Any] | None:
        """The configuration dataclass (imported now), or None."""
        if self.config is None:
            return None
        cls = resolve(self.config)
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            raise TypeError(f"config {self.config} of stage {self.name!r} is not a dataclass")
        return cls

    def resolve_function(self) -> Callable[..., Any]:
        """The stage's function (imported now)."""
        func = resolve(self.function)
        if not callable(func):
            raise TypeError(f"function {self.function} of stage {self.name!r} is not callable")
        return func


def resolve(path: str) -> Any:
    """The object named by ``"package.module:name"``."""
    module_name, _, attr = path.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def check_order(stages: Iterable[Stage]) -> tuple[Stage, ...]:
    """``stages`` as a tuple, after checking that the order is one a recording can go through.

    Every input of a stage is a source or an output of an earlier stage; names, commands and job
    kinds are unique. Raises ``ValueError`` naming the first problem.
    """
    ordered = tuple(stages)
    available = set(SOURCES)
    seen: dict[str, set[str]] = {"name": set(), "command": set(), "job kind": set()}
    for stage in ordered:
        missing = [n for n in stage.inputs if n not in available]
        if missing:
            raise ValueError(f"stage {stage.name!r} reads {missing}, which no earlier stage writes")
        for what, value in (
            ("name", stage.name),
            ("command", stage.command_name),
            ("job kind", stage.job_kind),
        ):
            if value is None:
                continue
            if value in seen[what]:
                raise ValueError(f"two stages have the {what} {value!r}")
            seen[what].add(value)
        available.update(stage.outputs)
    return ordered


STAGES: tuple[Stage, ...] = check_order(
    (
        Stage(
            "ingest", ("recording",), ("frames", "poses"),
            "pipeline.ingest.limits:IngestLimits", "pipeline.ingest.run:ingest_source",
            "Ingest a recording (from an import folder) as a new sequence.",
            job_kind="sequence.ingest",
        ),
        Stage(
            "fuse", ("frames", "poses"), ("map",),
            "pipeline.mapping.fusion:FusionConfig", "pipeline.mapping.fusion:fuse_frames",
            "Fuse a sequence's posed frames into its global map (TSDF for organized frames, "
            "else voxel averaging).",
            job_kind="map.fuse",
        ),
        Stage(
            "ground", ("map",), ("ground",),
            "pipeline.ground.ransac:RansacConfig", "pipeline.ground.ransac:ransac_ground",
            "Fit the map's ground (RANSAC plane, checked; else the terrain model).",
            command=None,
        ),
        Stage(
            "cluster", ("map", "ground"), ("clusters",),
            "pipeline.cluster.run:ClusterConfig", "pipeline.cluster.run:cluster_map",
            "Remove the ground and cluster the map into tree candidates (new run).",
            job_kind="map.cluster",
        ),
        Stage(
            "labels", ("frames", "poses", "reviewed_clusters", "ground"), ("labels",),
            "pipeline.labels:LabelConfig", "pipeline.labels:label_sequence",
            "Per-frame boxes of the accepted clusters, with the visibility check.",
            job_kind="labels.generate",
        ),
        Stage(
            "sparsify", ("frames",), ("sparse_frames",),
            "pipeline.sparsify.cells:SparsifyConfig", "pipeline.sparsify:sparsify",
            "Sparsify every frame to 128 pseudo-lidar scan lines.",
            job_kind="frames.sparsify",
        ),
        Stage(
            "export", ("sparse_frames", "labels"), ("dataset",),
            "pipeline.export.manifest:ExportConfig", "pipeline.export.kitti_export:export_kitti",
            "Export labeled, sparsified sequences as a KITTI-style training set.",
            job_kind="dataset.export",
        ),
        Stage(
            "baseline", ("frames",), ("detections",),
            "pipeline.baseline:BaselineConfig", "pipeline.baseline:detect_sequence",
            "The paper's baseline: DBSCAN on each single frame.",
            job_kind="detect.baseline",
        ),
        Stage(
            "train", ("dataset",), ("model",),
            "pipeline.detectors.training.config:TrainConfig",
            "pipeline.detectors.training.trainer:train",
            "Train a tree detector (bev|pointrcnn) on KITTI exports; resumes when re-queued.",
            job_kind="model.train",
        ),
        Stage(
            "detect", ("model", "sparse_frames"), ("detections",),
            None, "pipeline.detectors.registry:load_detector",
            "Run a trained model or the baseline over frames of a sequence (a detection run).",
            job_kind="model.detect",
        ),
        Stage(
            "track", ("detections", "poses"), ("tracks", "tree_map"),
            "pipeline.tracking.config:TrackerConfig", "pipeline.tracking.sequence:track_sequence",
            "Track a detection run in the world frame: per-frame tracks and the tree map.",
            job_kind="map.track",
        ),
        Stage(
            "evaluate", ("detections", "labels"), ("report",),
            "pipeline.evaluation.range_bins:RangeBinConfig", "pipeline.evaluation.report:build_report",
            "Range-binned evaluation of detectors (and their tree maps) against ground truth.",
            job_kind="map.evaluate",
        ),
        Stage(
            "seed-review", ("map", "ground", "tree_map"), ("clusters",),
            "pipeline.cluster.seed:SeedConfig", "pipeline.cluster.seed:clusters_from_tree_map",
            "Propose the trees of a tree map (latest or given track run) as a new clustering "
            "run, for the reviewer to correct.",
            job_kind="map.seed_review",
            command=None,
        ),
    )
)  # fmt: skip
"""Every stage, in the order a recording goes through them."""


def stage_named(name: str, stages: Iterable[Stage] = STAGES) -> Stage:
    """The stage called ``name``; ``KeyError`` naming the known ones otherwise."""
    for stage in stages:
        if stage.name == name:
            return stage
    known = ", ".join(s.name for s in stages)
    raise KeyError(f"no stage {name!r} (known: {known})")
