"""Choices and defaults of the command options, importable without the services.

``arborist --help`` must not import SQLAlchemy, SciPy, Open3D or PyTorch, so the option
declarations cannot take their choices from ``app.models`` or their defaults from the services'
parameter models. They live here as plain values; ``tests/test_cli_help.py`` checks each one
against its source of truth (``Role``, ``JobStatus``, ``ClusterParams``, ``FuseParams``,
``pipeline.ingest.open.FORMATS`` ...), so they cannot drift apart.
"""

from __future__ import annotations

from enum import StrEnum


class Ground(StrEnum):
    """Ground removal of ``arborist cluster`` (``ClusterParams.ground``)."""

    ransac = "ransac"
    terrain = "terrain"


class IngestFormat(StrEnum):
    """Recording formats of ``arborist ingest`` (``pipeline.ingest.open.FORMATS`` and auto)."""

    auto = "auto"
    folder = "folder"
    stereo = "stereo"
    depth = "depth"
    pointfiles = "pointfiles"
    rosbag = "rosbag"
    map = "map"


class RoleName(StrEnum):
    """Roles of ``arborist user add`` (``app.models.Role``)."""

    admin = "admin"
    lead = "lead"
    annotator = "annotator"
    viewer = "viewer"


class JobState(StrEnum):
    """Job states of ``arborist jobs list --status`` (``app.models.JobStatus``)."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


# arborist fuse (FuseParams, RefineParams)
FUSE_VOXEL_M = 0.015
FUSE_MAX_RANGE_M = 4.5
FUSE_MIN_OBSERVATIONS = 2
REFINE_CORRECTION_GAIN = 1.0

# arborist cluster (ClusterParams)
CLUSTER_GROUND = Ground.ransac
CLUSTER_EPS_M = 0.1
CLUSTER_MIN_SAMPLES = 10
CLUSTER_MIN_CLUSTER_POINTS = 2000

# arborist labels (LabelParams)
LABELS_MAX_RANGE_M = 15.0
LABELS_MIN_POINTS_INSIDE = 1

# arborist sparsify (SparsifyParams)
SPARSIFY_LINES = 128
SPARSIFY_AZIMUTH_BINS = 512

# arborist baseline (BaselineParams)
BASELINE_MIN_CLUSTER_POINTS = 2000
