"""``arborist --help``: light imports, choices listed, no ``<bool>``, defaults equal the services'."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, get_args

import pytest
import typer
import typer.testing

from app.cli import options as opt
from app.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "open3d", "scipy", "sqlalchemy", "sqlmodel", "alembic", "app.services")

PROBE = """
import json, sys
from app.cli.main import main
try:
    main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
heavy = [m for m in {heavy!r} if m in sys.modules]
print(json.dumps({{"code": code, "heavy": heavy}}), file=sys.stderr)
"""


def _probe(*args: str) -> dict[str, Any]:
    """Run the CLI with ``args`` in a fresh interpreter; its exit code and the heavy modules
    it imported."""
    result = subprocess.run(
        [sys.executable, "-c", PROBE.format(heavy=HEAVY), *args],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if not k.startswith("ARBORIST_")},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    last = result.stderr.strip().splitlines()[-1]
    found: dict[str, Any] = json.loads(last)
    found["stdout"] = result.stdout
    return found


@pytest.mark.parametrize(
    "args",
    [("--help",), ("cluster", "--help"), ("jobs", "list", "--help"), ("train", "--help")],
)
def test_help_imports_no_heavy_module(args: tuple[str, ...]) -> None:
    found = _probe(*args)
    assert found["code"] == 0
    assert "Usage: arborist" in found["stdout"]
    assert found["heavy"] == []


def _help(*args: str) -> str:
    result = typer.testing.CliRunner().invoke(app, [*args, "--help"], prog_name="arborist")
    assert result.exit_code == 0, result.output
    return result.output


def _commands() -> list[tuple[str, ...]]:
    """Every command path (``("jobs", "list")``, ``("fuse",)``, ...)."""
    root = typer.main.get_command(app)
    found: list[tuple[str, ...]] = []
    commands = getattr(root, "commands", {})
    for name, command in commands.items():
        sub = getattr(command, "commands", None)
        if sub:
            found.extend((name, inner) for inner in sub)
        else:
            found.append((name,))
    return found


def test_choices_are_listed_and_flags_have_no_metavar() -> None:
    assert "--ground <ransac|terrain>" in _help("cluster")
    assert "--format <auto|folder|stereo|depth|pointfiles|rosbag|map>" in _help("ingest")
    assert "--role <admin|lead|annotator|viewer>" in _help("user", "add")
    assert "--status <queued|running|succeeded|failed|cancelled>" in _help("jobs", "list")
    simulate = _help("simulate")
    assert "--overwrite  " in simulate
    assert "--drift / --no-drift" in simulate


def test_no_command_help_shows_a_bool_metavar_or_rich_boxes() -> None:
    commands = _commands()
    assert len(commands) >= 25
    for path in commands:
        output = _help(*path)
        assert "<bool>" not in output, path
        assert "╭" not in output, path


def test_option_choices_match_their_sources() -> None:
    from app.models import JobStatus, Role
    from app.services.clustering import ClusterParams
    from pipeline.ingest.open import FORMATS

    assert [g.value for g in opt.Ground] == list(
        get_args(ClusterParams.model_fields["ground"].annotation)
    )
    assert [f.value for f in opt.IngestFormat] == ["auto", *FORMATS]
    assert [r.value for r in opt.RoleName] == [r.value for r in Role]
    assert [s.value for s in opt.JobState] == [s.value for s in JobStatus]


def test_option_defaults_match_the_services() -> None:
    from app.services.clustering import ClusterParams
    from app.services.detection import BaselineParams
    from app.services.labeling import LabelParams, SparsifyParams
    from app.services.mapping import FuseParams

    fuse = FuseParams()
    assert (
        fuse.voxel_m,
        fuse.max_range_m,
        fuse.min_observations,
    ) == (opt.FUSE_VOXEL_M, opt.FUSE_MAX_RANGE_M, opt.FUSE_MIN_OBSERVATIONS)
    assert fuse.refine.correction_gain == opt.REFINE_CORRECTION_GAIN
    cluster = ClusterParams()
    assert (
        opt.CLUSTER_GROUND.value,
        opt.CLUSTER_EPS_M,
        opt.CLUSTER_MIN_SAMPLES,
        opt.CLUSTER_MIN_CLUSTER_POINTS,
    ) == (cluster.ground, cluster.eps_m, cluster.min_samples, cluster.min_cluster_points)
    label = LabelParams()
    assert (
        label.max_range_m,
        label.min_points_inside,
    ) == (opt.LABELS_MAX_RANGE_M, opt.LABELS_MIN_POINTS_INSIDE)
    sparse = SparsifyParams()
    assert (
        sparse.n_lines,
        sparse.n_azimuth_bins,
    ) == (opt.SPARSIFY_LINES, opt.SPARSIFY_AZIMUTH_BINS)
    assert BaselineParams().min_cluster_points == opt.BASELINE_MIN_CLUSTER_POINTS


def test_the_commands_use_those_defaults() -> None:
    root = typer.main.get_command(app)
    commands = getattr(root, "commands", {})

    def default(command: str, option: str) -> Any:
        params = {p.name: p for p in commands[command].params}
        return params[option].default

    assert default("fuse", "voxel_m") == opt.FUSE_VOXEL_M
    assert default("fuse", "refine_gain") == opt.REFINE_CORRECTION_GAIN
    assert default("cluster", "eps_m") == opt.CLUSTER_EPS_M
    assert default("cluster", "ground") == opt.Ground.ransac
    assert default("sparsify", "lines") == opt.SPARSIFY_LINES
    assert default("labels", "max_range_m") == opt.LABELS_MAX_RANGE_M
    assert default("baseline", "min_cluster_points") == opt.BASELINE_MIN_CLUSTER_POINTS
