"""Demo preparation: an admin with a fresh password and a simulated plot ready for review."""

from __future__ import annotations

import os
from collections.abc import Callable

from app.cli.common import open_runtime
from app.db.engine import session_scope
from app.jobs.executors import make_executor
from app.models import Role, UserCreate, UserUpdate
from app.runtime import Runtime
from app.services import auth as auth_service
from app.services import clustering, ingest, mapping
from app.services import sequences as sequence_service
from app.services import users as user_service
from app.services.errors import NotFound
from app.services.passwords import generate_password
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence

DEMO_ADMIN = "admin"
DEMO_SEQUENCE = "demo-plot"
DEMO_SIM = SimConfig(
    seed=7,
    scene=SceneConfig(layout="rows", plot_size_m=30.0, row_background_trees=8),
    camera=CameraIntrinsics().resized(640, 360),
    frame_stride=5,
)


def prepare_admin(runtime: Runtime) -> tuple[str, str]:
    """Create the ``admin`` user, or give it a new password (revoking its sessions)."""
    password = generate_password()
    with session_scope(runtime.engine) as session:
        user = user_service.get_user_by_name(session, username=DEMO_ADMIN)
        if user is None or user.id is None:
            user_service.create_user(
                session, data=UserCreate(username=DEMO_ADMIN, role=Role.admin, password=password)
            )
        else:
            user_service.update_user(
                session,
                user_id=user.id,
                data=UserUpdate(password=password, role=Role.admin, is_active=True),
            )
            auth_service.revoke_all(session, user_id=user.id)
    return DEMO_ADMIN, password


def prepare_plot(runtime: Runtime, say: Callable[[str], None], sim: SimConfig = DEMO_SIM) -> None:
    """Simulate, ingest, fuse and cluster the demo plot unless it is already there."""
    settings = runtime.settings
    with session_scope(runtime.engine) as session:
        try:
            sequence = sequence_service.get_sequence_by_name(session, name=DEMO_SEQUENCE)
        except NotFound:
            sequence = None
        if sequence is not None and clustering.latest_cluster_set(
            session, sequence_id=sequence.id or 0
        ):
            say(f"demo plot {DEMO_SEQUENCE!r} is ready (sequence {sequence.id})")
            return
        folder = settings.data_dir / "incoming" / DEMO_SEQUENCE
        executor = make_executor(settings)
        try:
            if sequence is None:
                if not (folder / "poses.txt").is_file():
                    say("simulating a forest walk (a minute or two)...")
                    generate_sequence(folder, sim, overwrite=True, workers=os.cpu_count() or 1)
                say("ingesting...")
                sequence = ingest.ingest_sequence(
                    session,
                    sequences_dir=settings.sequences_dir,
                    data_dir=settings.data_dir,
                    path=folder,
                    name=DEMO_SEQUENCE,
                    description="Simulated walk between two rows of trees (arborist demo).",
                    actor_id=None,
                    executor=executor,
                )
            say("fusing the global map...")
            mapping.fuse_sequence(
                session,
                data_dir=settings.data_dir,
                sequence_id=sequence.id or 0,
                params=mapping.FuseParams(),
                actor_id=None,
                executor=executor,
            )
            say("clustering...")
            run = clustering.cluster_sequence(
                session,
                data_dir=settings.data_dir,
                sequence_id=sequence.id or 0,
                params=clustering.ClusterParams(),
                actor_id=None,
            )
        finally:
            executor.close()
        say(f"demo plot ready: {run.cluster_count} clusters to review")


def prepare_demo(say: Callable[[str], None] = print) -> tuple[str, str]:
    runtime = open_runtime()
    try:
        prepare_plot(runtime, say)
        return prepare_admin(runtime)
    finally:
        runtime.close()
