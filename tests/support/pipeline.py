"""A small simulated sequence taken through ingest, fusion and clustering (shared by tests)."""

from __future__ import annotations

from pathlib import Path

from sqlmodel import Session

from app.models import ClusterSet, Sequence
from app.runtime import Runtime
from app.services import clustering, ingest, mapping
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence

SMALL_SIM = SimConfig(
    seed=4,
    scene=SceneConfig(layout="rows", plot_size_m=16.0, row_tree_spacing_m=3.0, row_spacing_m=4.0),
    camera=CameraIntrinsics().resized(320, 180),
    n_frames=240,
    frame_stride=8,
    drift=None,
)


def simulated_sequence(
    runtime: Runtime, session: Session, tmp_path: Path, name: str = "plot"
) -> tuple[Sequence, Path]:
    out = tmp_path / f"sim-{name}"
    generate_sequence(out, SMALL_SIM)
    sequence = ingest.ingest_sequence(
        session,
        sequences_dir=runtime.settings.sequences_dir,
        data_dir=runtime.settings.data_dir,
        path=out,
        name=name,
        actor_id=None,
    )
    sequence = mapping.fuse_sequence(
        session,
        data_dir=runtime.settings.data_dir,
        sequence_id=sequence.id or 0,
        params=mapping.FuseParams(max_range_m=6.0),
        actor_id=None,
    )
    return sequence, out


def clustered(
    runtime: Runtime, session: Session, sequence: Sequence, **params: object
) -> ClusterSet:
    return clustering.cluster_sequence(
        session,
        data_dir=runtime.settings.data_dir,
        sequence_id=sequence.id or 0,
        params=clustering.ClusterParams(**params),  # type: ignore[arg-type]
        actor_id=None,
    )
