"""Running a declared stage (:mod:`pipeline.stages`) that has no service of its own on a sequence.

The built-in stages have services that keep their runs in the database (clustering runs, label
sets, detection runs, ...). A stage declared with only its function runs here: its inputs are read
from the sequence's array store (an artefact of :data:`pipeline.store.layout.STORED_ARTEFACTS`, or
an output of an earlier declared stage), its function is called as ``function(inputs, config)``
and returns one array per declared output, and each output is written to
:func:`pipeline.store.layout.stage_output_key`. Every run is audited (``stage.run``) and committed;
a failure leaves no output written.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, create_model
from sqlmodel import Session

from app.services import audit
from app.services.errors import InvalidInput
from app.services.schema import build_config, params_model
from app.services.sequences import get_sequence
from app.services.storage import sequence_store, storage_errors
from pipeline.stages import STAGES, Stage
from pipeline.store.layout import STORED_ARTEFACTS, stage_output_key

__all__ = ["DeclaredStageParams", "declared_job_params", "input_keys", "run_declared_stage"]


class DeclaredStageParams(BaseModel):
    """Base of the job parameters of a declared stage: the sequence and the stage's config."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stage: ClassVar[Stage]
    sequence_id: int = Field(ge=1, description="Sequence the stage runs on.")


def declared_job_params(stage: Stage) -> type[DeclaredStageParams]:
    """The job parameter model of ``stage``: ``sequence_id`` and ``config`` (from its dataclass)."""
    config_class = stage.config_class()
    fields: dict[str, Any] = {}
    if config_class is not None:
        config_model = params_model(config_class)
        fields["config"] = (config_model, Field(default_factory=config_model))
    model = create_model(
        f"{stage.name.title().replace('-', '')}JobParams", __base__=DeclaredStageParams, **fields
    )
    model.stage = stage
    return model


def input_keys(stage: Stage, stages: Iterable[Stage] = STAGES) -> dict[str, str]:
    """Store key of each input of ``stage``; :class:`InvalidInput` for one it cannot read."""
    earlier: dict[str, str] = {}
    for other in stages:
        if other.name == stage.name:
            break
        for artefact in other.outputs:
            earlier[artefact] = stage_output_key(other.name, artefact)
    keys = {}
    for artefact in stage.inputs:
        key = STORED_ARTEFACTS.get(artefact) or earlier.get(artefact)
        if key is None:
            raise InvalidInput(
                f"stage {stage.name!r} reads {artefact!r}, which is not one array of the store; "
                "a stage reading it needs a service of its own"
            )
        keys[artefact] = key
    return keys


def run_declared_stage(
    session: Session,
    *,
    data_dir: Path,
    sequence_id: int,
    stage: Stage,
    config: BaseModel | Mapping[str, Any] | None = None,
    stages: Iterable[Stage] = STAGES,
    actor_id: int | None,
) -> dict[str, Any]:
    """Run ``stage`` on the sequence; the result names each output's key and shape. Commits."""
    stages = tuple(stages)
    sequence = get_sequence(session, sequence_id=sequence_id)
    config_class = stage.config_class()
    built = None
    if config_class is not None:
        built = build_config(config_class, config or {}, what=f"stage {stage.name!r}")
    keys = input_keys(stage, stages if stage in stages else (*stages, stage))
    store = sequence_store(data_dir, sequence)
    with storage_errors():
        inputs = {artefact: np.asarray(store.read(key)) for artefact, key in keys.items()}
    try:
        outputs = stage.resolve_function()(inputs, built)
    except ValueError as exc:
        raise InvalidInput(f"stage {stage.name!r} on {sequence.name!r}: {exc}") from exc
    if not isinstance(outputs, Mapping) or set(outputs) != set(stage.outputs):
        got = sorted(outputs) if isinstance(outputs, Mapping) else type(outputs).__name__
        raise TypeError(f"stage {stage.name!r} must return arrays {list(stage.outputs)}, got {got}")
    written: dict[str, Any] = {}
    try:
        with storage_errors():
            for artefact in stage.outputs:
                array = np.asarray(outputs[artefact])
                key = stage_output_key(stage.name, artefact)
                store.write(key, array)
                written[artefact] = {"key": key, "shape": list(array.shape)}
        audit.record(
            session,
            user_id=actor_id,
            action="stage.run",
            object_type="sequence",
            object_id=sequence.id,
            after={"stage": stage.name, "outputs": written},
        )
        session.commit()
    except BaseException:
        session.rollback()
        for item in written.values():
            store.delete(item["key"], missing_ok=True)
        raise
    return {"stage": stage.name, "sequence_id": sequence.id, "outputs": written}
