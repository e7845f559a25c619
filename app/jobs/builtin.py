"""The job kinds that ship with Arborist, registered at start-up: one per declared stage.

The kinds are derived from :data:`pipeline.stages.STAGES` (name, description); a stage whose runs
a service keeps names its parameter model and handler in :data:`SERVICE_JOBS`.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from app.jobs.registry import JobKind, register
from app.models import Role
from app.services.inventory import InventorySpec
from app.services.stage_runs import declared_job_params
from pipeline.stages import STAGES, Stage, resolve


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


SERVICE_JOBS: dict[str, tuple[str, str]] = {
    "ingest": ("app.jobs.builtin:IngestParams", "app.jobs.handlers.ingest:ingest_recording"),
    "fuse": ("app.services.mapping:FuseJobParams", "app.jobs.handlers.pipeline:fuse"),
    "cluster": ("app.services.clustering:ClusterJobParams", "app.jobs.handlers.pipeline:cluster"),
    "labels": ("app.services.labeling:LabelJobParams", "app.jobs.handlers.pipeline:labels"),
    "sparsify": ("app.services.labeling:SparsifyJobParams", "app.jobs.handlers.pipeline:sparsify"),
    "export": ("app.services.exports:ExportParams", "app.jobs.handlers.pipeline:export"),
    "baseline": ("app.services.detection:BaselineJobParams", "app.jobs.handlers.pipeline:baseline"),
    "train": ("app.services.model_runs:TrainSpec", "app.jobs.handlers.models:train"),
    "detect": ("app.services.detection:DetectJobParams", "app.jobs.handlers.models:detect"),
    "track": ("app.services.tracking:TrackJobParams", "app.jobs.handlers.models:track"),
    "evaluate": ("app.services.evaluation:EvaluateJobParams", "app.jobs.handlers.models:evaluate"),
    "seed-review": (
        "app.services.clustering:SeedJobParams",
        "app.jobs.handlers.pipeline:seed_review",
    ),
}
"""Stage name -> (job parameter model, handler) of the stages whose runs a service keeps in the
database. A declared stage not listed runs through :mod:`app.services.stage_runs`."""

DECLARED_STAGE_HANDLER = "app.jobs.handlers.stage:run_declared"


def stage_job_kinds(stages: Iterable[Stage] = STAGES) -> list[JobKind]:
    """The job kind of every stage of ``stages`` that has one (:attr:`Stage.job_kind`).

    Its name and description are the stage's; its parameters and handler those of its service
    (:data:`SERVICE_JOBS`), or, for a stage without one, the declared-stage runner's: parameters
    generated from the stage's configuration dataclass.
    """
    kinds = []
    for stage in stages:
        if stage.job_kind is None:
            continue
        if stage.name in SERVICE_JOBS:
            params_path, handler = SERVICE_JOBS[stage.name]
            params_model = resolve(params_path)
        else:
            params_model, handler = declared_job_params(stage), DECLARED_STAGE_HANDLER
        kinds.append(
            JobKind(
                name=stage.job_kind,
                params_model=params_model,
                handler=handler,
                required_role=Role.lead,
                description=stage.description,
            )
        )
    return kinds


def register_builtin() -> None:
    """Register every built-in kind: one per declared stage, and ``storage.verify`` (idempotent)."""
    for kind in stage_job_kinds(STAGES):
        register(kind)
    register(
        JobKind(
            name="storage.verify",
            params_model=VerifyStorageParams,
            handler="app.jobs.handlers.storage:verify_sequence_storage",
            required_role=Role.lead,
            description="Check sizes and checksums of every array stored for a sequence.",
        )
    )
