"""Demo preparation: an admin with a fresh password and a simulated plot ready for review."""

from __future__ import annotations

import errno
import os
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from app.cli.common import open_runtime, progress_bar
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
from app.services.review.progress import review_progress
from app.services.storage import ProgressCallback
from app.settings import get_settings
from pipeline.sim import CameraIntrinsics, SceneConfig, SimConfig, generate_sequence

DEMO_ADMIN = "admin"
DEMO_SEQUENCE = "demo-plot"
DEMO_SIM = SimConfig(
    seed=7,
    scene=SceneConfig(layout="rows", plot_size_m=30.0, row_background_trees=8),
    camera=CameraIntrinsics().resized(640, 360),
    frame_stride=5,
)


class PortInUse(RuntimeError):
    """The demo's port is taken (another instance, or another program)."""


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`PortInUse` naming the port (and how to pick another) when it cannot be bound.

    Checked before any work, so a second ``make demo`` next to a running server changes nothing
    (no new admin password, no new run).
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # uvicorn binds with SO_REUSEADDR too: a port in TIME_WAIT is free for it, a listener is not.
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUse(
                    f"port {port} on {host} is already in use (is another Arborist server "
                    f"running?). Stop it, or pick another port: ARBORIST_PORT=8081 make demo "
                    f"(or arborist demo --port 8081)"
                ) from exc
            raise


@contextmanager
def _phase_bar(say: Callable[[str], None], desc: str) -> Iterator[ProgressCallback]:
    """Say ``desc`` and show a progress bar (on a terminal) for the frames of that phase."""
    say(f"{desc}...")
    with progress_bar(f"  {desc}", leave=False) as progress:
        yield progress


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
                    with _phase_bar(say, "simulating a forest walk (a minute or two)") as bar:
                        generate_sequence(
                            folder, sim, overwrite=True, workers=os.cpu_count() or 1,
                            on_progress=bar,
                        )  # fmt: skip
                with _phase_bar(say, "ingesting") as bar:
                    sequence = ingest.ingest_sequence(
                        session,
                        sequences_dir=settings.sequences_dir,
                        data_dir=settings.data_dir,
                        path=folder,
                        name=DEMO_SEQUENCE,
                        description="Simulated walk between two rows of trees (arborist demo).",
                        actor_id=None,
                        executor=executor,
                        on_progress=bar,
                    )
            with _phase_bar(say, "fusing the global map (a few minutes)") as bar:
                mapping.fuse_sequence(
                    session,
                    data_dir=settings.data_dir,
                    sequence_id=sequence.id or 0,
                    params=mapping.FuseParams(),
                    actor_id=None,
                    executor=executor,
                    on_progress=bar,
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
        progress = review_progress(session, sequence_id=run.sequence_id)
        say(f"demo plot ready: {progress.summary}")  # the dashboard and the review panel say it too


def prepare_demo(
    say: Callable[[str], None] = print, *, host: str | None = None, port: int | None = None
) -> tuple[str, str]:
    """Check the port first (:class:`PortInUse`), then prepare the plot and the admin."""
    settings = get_settings()
    check_port_free(host or settings.host, port or settings.port)
    runtime = open_runtime(settings)
    try:
        prepare_plot(runtime, say)
        return prepare_admin(runtime)
    finally:
        runtime.close()
