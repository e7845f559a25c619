"""The job kinds that ship with Arborist, registered at start-up."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.jobs.registry import JobKind, register
from app.models import Role
from app.services.inventory import InventorySpec


class VerifyStorageParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sequence_id: int = Field(ge=1, description="Sequence whose stored arrays are checked.")


class IngestParams(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    path: str = Field(min_length=1, max_length=4096, description="Recording file or folder.")
    name: str = Field(min_length=1, max_length=128, description="Name of the new sequence.")
    format: str = Field(default="auto", max_length=32, description="Recording format or auto.")
    options: dict[str, Any] = Field(default_factory=dict, description="Format options.")
    description: str = Field(default="", max_length=4000)
    inventory: InventorySpec | None = Field(
        default=None, description="An optional field inventory (ground truth) to store with it."
    )


def register_builtin() -> None:
    """Register every built-in kind (idempotent)."""
    from app.services.clustering import ClusterJobParams, SeedJobParams
    from app.services.detection import BaselineJobParams
    from app.services.exports import ExportParams
    from app.services.labeling import LabelJobParams, SparsifyJobParams
    from app.services.mapping import FuseJobParams

    register(
        JobKind(
            name="map.fuse",
            params_model=FuseJobParams,
            handler="app.jobs.handlers.pipeline:fuse",
            required_role=Role.lead,
            description="Fuse a sequence's posed frames into its global map (TSDF for organized frames, else voxel averaging).",
        )
    )
    register(
        JobKind(
            name="map.cluster",
            params_model=ClusterJobParams,
            handler="app.jobs.handlers.pipeline:cluster",
            required_role=Role.lead,
            description="Remove the ground and cluster the map into tree candidates (new run).",
        )
    )
    register(
        JobKind(
            name="labels.generate",
            params_model=LabelJobParams,
            handler="app.jobs.handlers.pipeline:labels",
            required_role=Role.lead,
            description="Per-frame boxes of the accepted clusters, with the visibility check.",
        )
    )
    register(
        JobKind(
            name="frames.sparsify",
            params_model=SparsifyJobParams,
            handler="app.jobs.handlers.pipeline:sparsify",
            required_role=Role.lead,
            description="Sparsify every frame to 128 pseudo-lidar scan lines.",
        )
    )
    register(
        JobKind(
            name="detect.baseline",
            params_model=BaselineJobParams,
            handler="app.jobs.handlers.pipeline:baseline",
            required_role=Role.lead,
            description="The paper's baseline: DBSCAN on each single frame.",
        )
    )
    register(
        JobKind(
            name="dataset.export",
            params_model=ExportParams,
            handler="app.jobs.handlers.pipeline:export",
            required_role=Role.lead,
            description="Export labeled, sparsified sequences as a KITTI-style training set.",
        )
    )
    register(
        JobKind(
            name="storage.verify",
            params_model=VerifyStorageParams,
            handler="app.jobs.handlers.storage:verify_sequence_storage",
            required_role=Role.lead,
            description="Check sizes and checksums of every array stored for a sequence.",
        )
    )
    register(
        JobKind(
            name="sequence.ingest",
            params_model=IngestParams,
            handler="app.jobs.handlers.ingest:ingest_recording",
            required_role=Role.lead,
            description="Ingest a recording (from an import folder) as a new sequence.",
        )
    )
    _register_learning_kinds()
    register(
        JobKind(
            name="map.seed_review",
            params_model=SeedJobParams,
            handler="app.jobs.handlers.pipeline:seed_review",
            required_role=Role.lead,
            description="Propose the trees of a tree map (latest or given track run) as a new "
            "clustering run, for the reviewer to correct.",
        )
    )


def _register_learning_kinds() -> None:
    """``model.train``, ``model.detect``, ``map.track``, ``map.evaluate`` (lead role)."""
    from app.services.detection import DetectJobParams
    from app.services.evaluation import EvaluateJobParams
    from app.services.model_runs import TrainSpec
    from app.services.tracking import TrackJobParams

    for name, params_model, handler, description in (
        ("model.train", TrainSpec, "train",
         "Train a tree detector (bev|pointrcnn) on KITTI exports; resumes when re-queued."),
        ("model.detect", DetectJobParams, "detect",
         "Run a trained model or the baseline over frames of a sequence (a detection run)."),
        ("map.track", TrackJobParams, "track",
         "Track a detection run in the world frame: per-frame tracks and the tree map."),
        ("map.evaluate", EvaluateJobParams, "evaluate",
         "Range-binned evaluation of detectors (and their tree maps) against ground truth."),
    ):  # fmt: skip
        register(
            JobKind(
                name=name,
                params_model=params_model,
                handler=f"app.jobs.handlers.models:{handler}",
                required_role=Role.lead,
                description=description,
            )
        )
