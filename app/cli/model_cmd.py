"""``arborist train / detect / track / evaluate``: detectors, the tracker and their evaluation.

The services (and through them PyTorch, SciPy, SQLAlchemy) are imported inside each command, so
``arborist --help`` stays light.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

from app.cli.common import build_params, cli_session

if TYPE_CHECKING:
    pass

SequenceName = Annotated[str, typer.Argument(help="Sequence name.")]
ModelName = Annotated[str, typer.Option("--model", help="A trained model's name, or baseline.")]


def _bar(total_label: str) -> Callable[[int, int], None]:
    def progress(done: int, total: int) -> None:
        if done == total or done % 10 == 0:
            typer.echo(f"{total_label}: {done}/{total} frames", err=True)

    return progress


def train(
    exports: Annotated[
        list[str],
        typer.Argument(help="KITTI export folders inside an export root, or dataset names."),
    ],
    model: Annotated[Literal["bev", "pointrcnn"], typer.Option("--model", help="Detector family.")],
    name: Annotated[str, typer.Option("--name", help="Register the model under this name.")],
    epochs: Annotated[int | None, typer.Option(help="Epochs (default: the family's).")] = None,
    max_minutes: Annotated[
        float | None,
        typer.Option(help="Wall-time bound: stop after the epoch that crosses it."),
    ] = None,
    device: Annotated[
        Literal["auto", "cpu", "cuda"], typer.Option(help="auto, cpu or cuda (never a fallback).")
    ] = "auto",
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Train a detector on one or more of the project's KITTI exports (train/val as written)."""
    from app.services import model_runs as model_service

    spec = build_params(
        model_service.TrainSpec, {"kind": "--model"}, name=name, kind=model, exports=exports,
        epochs=epochs, max_minutes=max_minutes, device=device, seed=seed,
    )  # fmt: skip

    def progress(fraction: float, message: str) -> None:
        typer.echo(f"{name}: {message} ({fraction:.0%})", err=True)

    with cli_session() as (runtime, session):
        roots = runtime.settings.allowed_export_roots
        existing = model_service.get_model_by_name(session, name=name, missing_ok=True)
        if existing is None:
            model_service.check_spec(
                session, data_dir=runtime.settings.data_dir, spec=spec, export_roots=roots
            )
        run = model_service.train_model(
            session,
            data_dir=runtime.settings.data_dir,
            spec=spec,
            actor_id=None,
            on_progress=progress,
            export_roots=roots,
        )
        summary = (
            f"model {run.name} ({run.kind}): {run.status}, {run.epochs_done} epochs in "
            f"{run.train_seconds / 60:.1f} min on {run.device}, checkpoint "
            f"{run.checkpoint_path} ({run.checkpoint_bytes / 1e6:.1f} MB)"
        )
    typer.echo(summary)


def detect(
    sequence: SequenceName,
    model: ModelName,
    frames: Annotated[
        str | None, typer.Option("--frames", help="a:b:step over the sequence's frames.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write DIR/NNNNNN.txt KITTI result files.")
    ] = None,
) -> None:
    """Run a registered model, or the paper's DBSCAN baseline, over a sequence's frames."""
    from app.jobs.executors import make_executor
    from app.services import detection as detection_service
    from app.services import sequences as sequence_service

    with cli_session() as (runtime, session):
        data_dir = runtime.settings.data_dir
        seq = sequence_service.get_sequence_by_name(session, name=sequence)
        executor = make_executor(runtime.settings)
        try:
            run = detection_service.detect(
                session, data_dir=data_dir, sequence_id=seq.id or 0, model=model, frames=frames,
                actor_id=None, executor=executor, on_progress=_bar(f"detect {sequence}"),
            )  # fmt: skip
        finally:
            executor.close()
        written = []
        if out is not None:
            written = detection_service.write_kitti_results(
                data_dir=data_dir, sequence=seq, run=run, out_dir=out
            )
        line = (
            f"detection run {run.id}: {model} on {sequence}, {run.detection_count} detections in "
            f"{len(run.frames)} frames"
        )
    typer.echo(line + (f"; {len(written)} files in {out}" if out is not None else ""))


def track(
    sequence: SequenceName,
    model: ModelName,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Write tree_map.csv, tree_map.geojson, tracks/NNNNNN.txt."),
    ] = None,
) -> None:
    """Track the latest detection run of a model (detecting first when there is none)."""
    from app.jobs.executors import make_executor
    from app.services import sequences as sequence_service
    from app.services import tracking as tracking_service

    with cli_session() as (runtime, session):
        data_dir = runtime.settings.data_dir
        seq = sequence_service.get_sequence_by_name(session, name=sequence)
        executor = make_executor(runtime.settings)
        try:
            run = tracking_service.track(
                session, data_dir=data_dir, sequence_id=seq.id or 0, model=model,
                actor_id=None, executor=executor, on_progress=_bar(f"track {sequence}"),
            )  # fmt: skip
        finally:
            executor.close()
        if out is not None:
            tracking_service.write_outputs(data_dir=data_dir, sequence=seq, run=run, out_dir=out)
        line = f"track run {run.id}: {model} on {sequence}, {run.tree_count} trees in the map"
    typer.echo(line + (f"; written to {out}" if out is not None else ""))


def evaluate(
    sequence: SequenceName,
    out: Annotated[Path, typer.Option("--out", help="Write report.json, CSV tables, PNG plots.")],
    models: Annotated[
        list[str],
        typer.Option(
            "--model",
            help="Model names or baseline: --model a b c, or --model a --model b.",
        ),
    ],
    more_models: Annotated[
        list[str] | None,
        typer.Argument(
            help="Further model names after the first --model value.", show_default=False
        ),
    ] = None,
    with_track: Annotated[
        bool, typer.Option("--track", help="Also track each detector and score its tree map.")
    ] = False,
) -> None:
    """Compare detectors (and their tree maps) with the sequence's ground truth.

    ``--model NAME|baseline...`` takes several names: the words after the sequence that are no
    option (``evaluate SEQ --model bev1 baseline --out DIR``) are further models.
    """
    models = [*models, *(more_models or [])]
    from app.jobs.executors import make_executor
    from app.services import evaluation as evaluation_service
    from app.services import sequences as sequence_service

    with cli_session() as (runtime, session):
        seq = sequence_service.get_sequence_by_name(session, name=sequence)
        executor = make_executor(runtime.settings)
        try:
            evaluation = evaluation_service.evaluate(
                session, data_dir=runtime.settings.data_dir, sequence_id=seq.id or 0,
                models=models, track=with_track, actor_id=None, executor=executor,
                on_progress=_bar(f"evaluate {sequence}"), out_dir=out,
            )  # fmt: skip
        finally:
            executor.close()
        line = (
            f"evaluation {evaluation.id} of {sequence} ({evaluation.truth_source} truth): "
            f"{len(evaluation.files)} files in {out}"
        )
    typer.echo(line)
