"""``arborist fuse / cluster / review / labels / sparsify / export``: the pipeline stages.

The services (and through them SciPy, Open3D, SQLAlchemy) are imported inside each command, so
``arborist --help`` stays light; option defaults come from :mod:`app.cli.options`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from app.cli import options as opt
from app.cli.common import (
    build_params,
    cli_session,
    fail,
    progress_bar,
)

if TYPE_CHECKING:
    from sqlmodel import Session

    from app.models import Sequence
    from app.runtime import Runtime
    from app.services.storage import ProgressCallback
    from pipeline.executor import Executor

Name = Annotated[str, typer.Argument(help="Sequence name.")]
T = TypeVar("T")


@contextmanager
def _stage(desc: str) -> Iterator[tuple[Runtime, Session, Executor, ProgressCallback]]:
    """A stage run from the command line: runtime, session, the settings' executor (closed
    afterwards) and a progress bar labelled ``desc``."""
    from app.jobs.executors import make_executor

    with cli_session() as (runtime, session), progress_bar(desc) as progress:
        executor = make_executor(runtime.settings)
        try:
            yield runtime, session, executor, progress
        finally:
            executor.close()


def _run_on_sequence(
    desc: str, name: str, service: Callable[..., T], params: object
) -> tuple[Sequence, T]:
    """Run ``service`` (a stage service taking ``session, data_dir, sequence_id, params,
    actor_id, executor, on_progress``) on the sequence called ``name`` within :func:`_stage`."""
    from app.services import sequences as sequence_service

    with _stage(desc) as (runtime, session, executor, progress):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        result = service(
            session,
            data_dir=runtime.settings.data_dir,
            sequence_id=sequence.id or 0,
            params=params,
            actor_id=None,
            executor=executor,
            on_progress=progress,
        )
    return sequence, result


def fuse(
    name: Name,
    voxel_m: Annotated[float, typer.Option(help="Voxel edge, metres.")] = opt.FUSE_VOXEL_M,
    max_range_m: Annotated[
        float, typer.Option(help="Horizontal range limit per frame, m.")
    ] = opt.FUSE_MAX_RANGE_M,
    min_observations: Annotated[
        int, typer.Option(help="Drop voxels seen fewer times.")
    ] = opt.FUSE_MIN_OBSERVATIONS,
    provided: Annotated[
        bool, typer.Option("--provided", help="Use the recording's map.ply instead of fusing.")
    ] = False,
    refine_poses: Annotated[
        bool,
        typer.Option(
            "--refine-poses",
            help="Refine drifted poses by ICP against the map before fusing (default "
            "RefineConfig; the refined poses are stored beside the original ones).",
        ),
    ] = False,
    refine_gain: Annotated[
        float,
        typer.Option(
            help="With --refine-poses: fraction of each ICP correction applied, (0, 1]; "
            "0.3 averages the registration noise of several frames."
        ),
    ] = opt.REFINE_CORRECTION_GAIN,
) -> None:
    """Build the global map of a sequence from its posed frames."""
    from app.services import mapping as mapping_service

    flags = {"use_provided_map": "--provided", "correction_gain": "--refine-gain"}
    refine = build_params(mapping_service.RefineParams, flags, correction_gain=refine_gain)
    fuse_params = build_params(
        mapping_service.FuseParams,
        flags,
        voxel_m=voxel_m,
        max_range_m=max_range_m,
        min_observations=min_observations,
        use_provided_map=provided,
        refine_poses=refine_poses,
        refine=refine,
    )
    _, sequence = _run_on_sequence(f"fuse {name}", name, mapping_service.fuse_sequence, fuse_params)
    typer.echo(f"map of {name}: {sequence.map_point_count} points")


def cluster(
    name: Name,
    ground: Annotated[
        opt.Ground, typer.Option(help="ransac (one plane, the paper) or terrain.")
    ] = opt.CLUSTER_GROUND,
    eps_m: Annotated[float, typer.Option(help="DBSCAN radius, metres.")] = opt.CLUSTER_EPS_M,
    min_samples: Annotated[
        int, typer.Option(help="DBSCAN core threshold.")
    ] = opt.CLUSTER_MIN_SAMPLES,
    min_cluster_points: Annotated[
        int, typer.Option(help="Proposed-tree threshold.")
    ] = opt.CLUSTER_MIN_CLUSTER_POINTS,
    from_tree_map: Annotated[
        bool,
        typer.Option(
            "--from-tree-map",
            help="Propose the trees of a track run's tree map instead of DBSCAN clusters: each "
            "mapped trunk's map points within its circle (the DBSCAN options are not used).",
        ),
    ] = False,
    track_run: Annotated[
        int | None,
        typer.Option("--track-run", help="With --from-tree-map: the track run (default: latest)."),
    ] = None,
    margin_m: Annotated[
        float,
        typer.Option(help="With --from-tree-map: added to each trunk's radius, metres."),
    ] = 0.1,
) -> None:
    """Remove the ground and cluster the map into a new run (review work carries over)."""
    from app.services import clustering as clustering_service
    from app.services import sequences as sequence_service

    if track_run is not None and not from_tree_map:
        fail("--track-run needs --from-tree-map", code=2)
    cluster_params = build_params(
        clustering_service.ClusterParams,
        ground=ground.value,
        eps_m=eps_m,
        min_samples=min_samples,
        min_cluster_points=min_cluster_points,
    )
    seed_params = build_params(
        clustering_service.SeedParams, {"margin_m": "--margin-m"},
        ground=ground.value, margin_m=margin_m,
    )  # fmt: skip
    with cli_session() as (runtime, session):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        if from_tree_map:
            run = clustering_service.cluster_from_tree_map(
                session, data_dir=runtime.settings.data_dir, sequence_id=sequence.id or 0,
                track_run_id=track_run, params=seed_params, actor_id=None,
            )  # fmt: skip
        else:
            run = clustering_service.cluster_sequence(
                session,
                data_dir=runtime.settings.data_dir,
                sequence_id=sequence.id or 0,
                params=cluster_params,
                actor_id=None,
            )
        clusters = clustering_service.list_clusters(session, cluster_set_id=run.id or 0)
    by_status: dict[str, int] = {}
    for c in clusters:
        by_status[str(c.status)] = by_status.get(str(c.status), 0) + 1
    summary = ", ".join(f"{n} {s}" for s, n in sorted(by_status.items())) or "no clusters"
    source = f" from the {run.params['source']}" if from_tree_map else ""
    typer.echo(f"cluster run {run.id} of {name}{source}: {summary}")
    if run.params.get("summary"):  # what the run found, or why it proposed nothing
        typer.echo(str(run.params["summary"]))


def review(
    name: Name,
    accept_proposed: Annotated[
        bool, typer.Option("--accept-proposed", help="Accept every proposed cluster.")
    ] = False,
) -> None:
    """Unattended review for scripts (the interactive review is in the browser)."""
    if not accept_proposed:
        fail("nothing to do: pass --accept-proposed", code=2)
    from app.services import clustering as clustering_service
    from app.services import review as review_service
    from app.services import sequences as sequence_service

    with cli_session() as (_runtime, session):
        sequence = sequence_service.get_sequence_by_name(session, name=name)
        run = clustering_service.latest_cluster_set(session, sequence_id=sequence.id or 0)
        if run is None or run.id is None:
            fail(f"sequence {name!r} has no cluster run yet; run `arborist cluster {name}`")
        accepted = review_service.accept_all_proposed(session, cluster_set_id=run.id, actor_id=None)
    typer.echo(f"accepted {accepted} proposed clusters of run {run.id}")


def labels(
    name: Name,
    max_range_m: Annotated[
        float, typer.Option(help="Horizontal range limit, metres.")
    ] = opt.LABELS_MAX_RANGE_M,
    min_points_inside: Annotated[
        int, typer.Option(help="Frame points a box must contain (0 turns the check off).")
    ] = opt.LABELS_MIN_POINTS_INSIDE,
    require_review: Annotated[
        bool,
        typer.Option(
            "--require-review",
            help="Refuse while the review is incomplete (else warn how much is left).",
        ),
    ] = False,
    sparsify: Annotated[
        bool,
        typer.Option(
            "--sparsify",
            help="Also sparsify every frame (default scan lines) in the same pass over the frames.",
        ),
    ] = False,
) -> None:
    """Per-frame labels from the accepted clusters of the latest run."""
    from app.services import labeling as labeling_service

    label_params = build_params(
        labeling_service.LabelParams,
        {"require_review": "--require-review"},
        max_range_m=max_range_m,
        min_points_inside=min_points_inside,
        require_review=require_review,
    )
    if sparsify:
        sparse_params = labeling_service.SparsifyParams()

        def both(session: Session, **kwargs: Any) -> tuple[Any, int]:
            return labeling_service.generate_labels_and_sparsify(
                session, sparsify=sparse_params, **kwargs
            )

        _, (label_set, total) = _run_on_sequence(f"labels {name}", name, both, label_params)
    else:
        _, label_set = _run_on_sequence(
            f"labels {name}", name, labeling_service.generate_labels, label_params
        )
    typer.echo(
        f"labels of {name}: {label_set.box_count} boxes in {label_set.labeled_frame_count} of "
        f"{label_set.frame_count} frames"
    )
    if sparsify:
        typer.echo(f"sparsified {name}: {total} points")
    if label_set.params.get("review_warning"):
        typer.echo(f"warning: {label_set.params['review_warning']}", err=True)


def sparsify(
    name: Name,
    lines: Annotated[int, typer.Option(help="Scan lines.")] = opt.SPARSIFY_LINES,
    azimuth_bins: Annotated[
        int, typer.Option(help="Azimuth cells over the view.")
    ] = opt.SPARSIFY_AZIMUTH_BINS,
) -> None:
    """Sparsify every frame to pseudo-lidar scan lines (-35..+35 degrees)."""
    from app.services import labeling as labeling_service

    sparse_params = build_params(
        labeling_service.SparsifyParams,
        {"n_lines": "--lines", "n_azimuth_bins": "--azimuth-bins"},
        n_lines=lines,
        n_azimuth_bins=azimuth_bins,
    )
    sequence, total = _run_on_sequence(
        f"sparsify {name}", name, labeling_service.sparsify_sequence, sparse_params
    )
    typer.echo(f"sparsified {name}: {total} points in {sequence.frame_count} frames")


def export(
    names: Annotated[list[str], typer.Argument(help="Sequence names, in output order.")],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Output folder (must not exist): a name or relative path inside the data "
            "directory's exports/ folder, or a path inside ARBORIST_EXPORT_ROOTS.",
        ),
    ],
    dataset_name: Annotated[
        str | None, typer.Option("--dataset-name", help="Default: the folder's name.")
    ] = None,
    val: Annotated[
        list[str] | None, typer.Option("--val", help="Sequences for validation (repeatable).")
    ] = None,
    all_train: Annotated[bool, typer.Option("--all-train", help="No validation split.")] = False,
    require_review: Annotated[
        bool,
        typer.Option(
            "--require-review",
            help="Refuse when a sequence's review is incomplete (else warn how much is left).",
        ),
    ] = False,
) -> None:
    """Export sequences as a KITTI-style training set (split by sequence)."""
    from app.services import exports as export_service

    export_params = build_params(
        export_service.ExportParams,
        {
            "name": "--dataset-name",
            "sequences": "NAMES",
            "val_sequences": "--val",
            "out_dir": "--out",
        },
        name=dataset_name or out.name,
        sequences=names,
        split="all_train" if all_train else "by_sequence",
        val_sequences=val or [],
        out_dir=str(out),
        require_review=require_review,
    )
    with _stage("export") as (runtime, session, executor, progress):
        dataset = export_service.export_dataset(
            session,
            data_dir=runtime.settings.data_dir,
            params=export_params,
            actor_id=None,
            executor=executor,
            on_progress=progress,
            export_roots=runtime.settings.allowed_export_roots,
        )
    typer.echo(
        f"exported {dataset.name}: {dataset.frame_count} frames, {dataset.label_count} labels "
        f"to {dataset.path}"
    )
    for warning in dataset.params.get("review_warnings") or []:
        typer.echo(f"warning: {warning}", err=True)


def baseline(
    name: Name,
    min_cluster_points: Annotated[
        int, typer.Option(help="Smallest reported cluster.")
    ] = opt.BASELINE_MIN_CLUSTER_POINTS,
) -> None:
    """Run the paper's single-frame DBSCAN baseline over every frame."""
    from app.services import detection as detection_service

    baseline_params = build_params(
        detection_service.BaselineParams, min_cluster_points=min_cluster_points
    )
    sequence, count = _run_on_sequence(
        f"baseline {name}", name, detection_service.run_baseline, baseline_params
    )
    typer.echo(f"baseline on {name}: {count} detections in {sequence.frame_count} frames")
