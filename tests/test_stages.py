"""The stages declared once (``pipeline.stages``): order as data, job kinds and commands derived.

A toy stage declared here (a configuration dataclass, a function and one ``Stage``) becomes a job
kind and a command without any other wiring, and runs on a sequence's stored map.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import typer
import typer.testing
from sqlmodel import Session

from app.cli.main import BESPOKE_COMMANDS
from app.cli.main import app as cli_app
from app.cli.stage_cmd import add_stage_commands
from app.jobs.builtin import SERVICE_JOBS, stage_job_kinds
from app.jobs.worker import Worker
from app.models import JobStatus, Role, Sequence
from app.runtime import Runtime
from app.services import jobs as job_service
from app.services.errors import InvalidInput
from app.services.job_kinds import all_kinds, register, unregister
from app.services.storage import sequence_store
from app.settings import get_settings
from pipeline.params import check_ranges, param
from pipeline.stages import ARTEFACTS, SOURCES, STAGES, Stage, check_order, stage_named
from pipeline.store.layout import MAP_POINTS_KEY, stage_output_key


@dataclass(frozen=True)
class ToyConfig:
    above_m: float = param(1.0, help="Count points higher than this.", unit="m", ge=0.0)
    top: int = param(3, help="How many of the highest points to keep.", ge=1)

    def __post_init__(self) -> None:
        check_ranges(self)


def count_high(inputs: Mapping[str, np.ndarray], config: ToyConfig) -> dict[str, np.ndarray]:
    points = inputs["map"]
    high = points[points[:, 2] > config.above_m]
    order = np.argsort(-high[:, 2], kind="stable")[: config.top]
    return {"high_count": np.array([len(high)]), "highest": high[order]}


TOY = Stage(
    "toy-count",
    ("map",),
    ("high_count", "highest"),
    "tests.test_stages:ToyConfig",
    "tests.test_stages:count_high",
    "Count the map points above a height.",
    job_kind="map.toy_count",
)
MAP = np.array([[0, 0, 0.5], [1, 0, 1.5], [2, 0, 2.5], [3, 0, 3.5], [4, 0, 0.0]], np.float32)


def test_the_order_is_one_a_recording_can_go_through() -> None:
    names = [s.name for s in STAGES]
    assert names == [
        "ingest", "fuse", "ground", "cluster", "labels", "sparsify", "export", "baseline",
        "train", "detect", "track", "evaluate", "seed-review",
    ]  # fmt: skip
    assert check_order(STAGES) == STAGES
    artefacts = {a for s in STAGES for a in (*s.inputs, *s.outputs)}
    assert artefacts <= set(ARTEFACTS)  # every built-in artefact is described
    assert set(SOURCES) <= set(ARTEFACTS)


def test_every_declared_config_and_function_resolves() -> None:
    for stage in STAGES:
        config = stage.config_class()
        assert config is None or dataclasses.is_dataclass(config), stage.name
        assert callable(stage.resolve_function()), stage.name


def test_a_stage_reading_what_no_earlier_stage_writes_is_refused() -> None:
    with pytest.raises(ValueError, match=r"stage 'toy-count' reads \['map'\], which no earlier"):
        check_order([TOY])
    with pytest.raises(ValueError, match="two stages have the name 'fuse'"):
        check_order([*STAGES, stage_named("fuse")])
    with pytest.raises(ValueError, match="lower-case words"):
        dataclasses.replace(TOY, name="Toy_Count")
    with pytest.raises(ValueError, match="is not 'module:name'"):
        dataclasses.replace(TOY, function="tests.test_stages.count_high")
    with pytest.raises(KeyError, match="no stage 'nope'"):
        stage_named("nope")


def test_job_kinds_are_the_stages_kinds(runtime: Runtime) -> None:
    derived = {k.name: k for k in stage_job_kinds(STAGES)}
    assert set(derived) == {s.job_kind for s in STAGES if s.job_kind}
    registered = {k.name: k for k in all_kinds()}
    # other tests register kinds of their own in the process-wide registry: a superset
    assert set(derived) | {"storage.verify"} <= set(registered)
    for stage in STAGES:
        if stage.job_kind:
            assert registered[stage.job_kind].description == stage.description
    assert set(SERVICE_JOBS) == {s.name for s in STAGES if s.job_kind}


def test_commands_follow_the_stages() -> None:
    names = [c.name for c in cli_app.registered_commands]
    stage_commands = [s.command_name for s in STAGES if s.command_name]
    assert [n for n in names if n in stage_commands] == stage_commands
    assert set(BESPOKE_COMMANDS) == {s.name for s in STAGES if s.command_name}


@pytest.fixture
def toy_sequence(runtime: Runtime, session: Session) -> Sequence:
    sequence = Sequence(name="toy", storage_dir="sequences/toy", map_point_count=len(MAP))
    session.add(sequence)
    session.commit()
    session.refresh(sequence)
    sequence_store(runtime.settings.data_dir, sequence).write(MAP_POINTS_KEY, MAP)
    return sequence


@pytest.fixture
def toy_kind() -> Iterator[None]:
    (kind,) = stage_job_kinds([TOY])
    register(kind)
    yield
    unregister(kind.name)


def test_a_toy_stage_declared_once_runs_as_a_job(
    runtime: Runtime, session: Session, toy_sequence: Sequence, toy_kind: None
) -> None:
    job = job_service.enqueue(
        session, kind="map.toy_count",
        params={"sequence_id": toy_sequence.id, "config": {"above_m": 1.0, "top": 2}},
        actor_id=None, actor_role=Role.lead,
    )  # fmt: skip
    ran = Worker(engine=runtime.engine, settings=runtime.settings).run_once()
    assert ran is not None and ran.id == job.id
    row = job_service.get_job(session, job_id=job.id or 0)
    session.refresh(row)
    assert row.status == JobStatus.succeeded, row.error
    assert row.result == {
        "stage": "toy-count",
        "sequence_id": toy_sequence.id,
        "outputs": {
            "high_count": {"key": "stages/toy-count/high_count", "shape": [1]},
            "highest": {"key": "stages/toy-count/highest", "shape": [2, 3]},
        },
    }
    store = sequence_store(runtime.settings.data_dir, toy_sequence)
    assert store.read(stage_output_key("toy-count", "high_count")).tolist() == [3]
    assert store.read(stage_output_key("toy-count", "highest"))[:, 2].tolist() == [3.5, 2.5]
    with pytest.raises(
        InvalidInput, match=r"config.above_m: Input should be greater than or equal"
    ):
        job_service.enqueue(
            session, kind="map.toy_count",
            params={"sequence_id": toy_sequence.id, "config": {"above_m": -1}}, actor_id=None,
        )  # fmt: skip


def test_a_toy_stage_declared_once_is_a_command(
    runtime: Runtime, toy_sequence: Sequence, monkeypatch: pytest.MonkeyPatch
) -> None:
    app = typer.Typer()
    add_stage_commands(app, (*STAGES, TOY), BESPOKE_COMMANDS)
    assert [c.name for c in app.registered_commands][-1] == "toy-count"
    monkeypatch.setenv("ARBORIST_DATA_DIR", str(runtime.settings.data_dir))
    monkeypatch.setenv("ARBORIST_EXECUTOR", "serial")
    get_settings.cache_clear()
    runner = typer.testing.CliRunner()
    try:
        shown = runner.invoke(app, ["toy-count", "--help"])
        assert "--above-m" in shown.output and "Count points higher than this (m)." in shown.output
        done = runner.invoke(app, ["toy-count", "toy", "--above-m", "2.0"])
        assert done.exit_code == 0, done.output
        assert "toy-count toy: high_count (1) -> stages/toy-count/high_count" in done.output
        bad = runner.invoke(app, ["toy-count", "toy", "--top", "0"])
        assert bad.exit_code == 1
        assert "stage 'toy-count': top must be >= 1, got 0" in bad.output
    finally:
        get_settings.cache_clear()
    store = sequence_store(runtime.settings.data_dir, toy_sequence)
    assert store.read(stage_output_key("toy-count", "high_count")).tolist() == [2]


def test_stage_outputs_live_in_the_layout(tmp_path: Path) -> None:
    assert stage_output_key("toy-count", "highest") == "stages/toy-count/highest"
    with pytest.raises(ValueError, match="must be 1 to 200 characters"):
        stage_output_key("toy count", "x")
