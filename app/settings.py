"""Application settings (pydantic-settings, environment prefix ``ARBORIST_``).

Nothing here touches the disk at import time. :func:`Settings.prepare` creates the data directory and the
secret key file on first use; :func:`get_settings` builds the settings once per process.
"""

from __future__ import annotations

import os
import secrets
from enum import StrEnum
from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from pipeline.ingest.limits import IngestLimits

SECRET_KEY_FILE = "secret_key"
DATABASE_FILE = "arborist.db"


class ExecutorKind(StrEnum):
    """Where frame-parallel work runs."""

    local = "local"
    serial = "serial"
    ray = "ray"


class Settings(BaseSettings):
    """Runtime configuration. Every field can be set as ``ARBORIST_<FIELD>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="ARBORIST_", extra="ignore")

    data_dir: Path = Field(default=Path("./arborist-data"), description="Root of all stored data.")
    database_url: str | None = Field(
        default=None, description="SQLAlchemy URL; default: a SQLite file in the data directory."
    )
    host: str = Field(default="127.0.0.1", description="Address the server binds to.")
    port: int = Field(default=8000, ge=1, le=65535, description="Port the server binds to.")
    executor: ExecutorKind = Field(
        default=ExecutorKind.local, description="Frame-parallel executor."
    )
    executor_workers: int = Field(
        default=0,
        ge=0,
        description="Processes for the local pool (CPUs of a local Ray instance); 0 = cores.",
    )
    ray_address: str | None = Field(
        default=None,
        description="executor=ray: the Ray cluster to connect to (e.g. 'ray://head:10001' or "
        "'auto'); unset: a local Ray instance (or RAY_ADDRESS). See docs/scale-out.md.",
    )
    worker_in_process: bool = Field(default=True, description="Run a job worker inside `serve`.")
    worker_poll_s: float = Field(default=0.5, gt=0, description="Idle poll interval of a worker.")
    heartbeat_s: float = Field(default=2.0, gt=0, description="Heartbeat interval of running jobs.")
    stale_after_s: float = Field(
        default=30.0, gt=0, description="A running job whose heartbeat is older is re-queued."
    )
    job_max_attempts: int = Field(default=3, ge=1, description="Attempts before a job is failed.")
    session_ttl_h: float = Field(default=24.0 * 7, gt=0, description="Login session lifetime.")
    cookie_secure: bool = Field(
        default=False, description="Mark the session cookie Secure (HTTPS)."
    )
    import_roots: list[Path] = Field(
        default_factory=list,
        description="Folders the API may ingest from (the CLI may ingest from anywhere); "
        "default: <data_dir>/incoming.",
    )
    export_roots: list[Path] = Field(
        default_factory=list,
        description="Folders dataset exports may be written into (API, jobs and CLI alike); "
        "default: <data_dir>/exports. An export's out_dir must lie strictly inside one.",
    )
    max_points_per_frame: int = Field(
        default=20_000_000,
        ge=1,
        description="Ingest: most points one frame may hold (checked from file headers first).",
    )
    max_recording_bytes: int = Field(
        default=64 * 1024**3,
        ge=1,
        description="Ingest: most bytes the stored arrays of one recording may take.",
    )
    orphan_grace_s: float = Field(
        default=600.0,
        ge=0,
        description="Staging folders (sequences/.incoming-*, exports/.*.tmp-*) untouched for longer "
        "are removed at start-up and by `arborist storage gc`.",
    )
    login_max_failures_per_user: int = Field(
        default=10, ge=1, description="Failed logins of one user name per window before 429."
    )
    login_max_failures_per_address: int = Field(
        default=30, ge=1, description="Failed logins from one client address per window before 429."
    )
    login_window_s: float = Field(
        default=300.0, gt=0, description="Window of the login throttle, seconds."
    )
    viewer_lod_points: int = Field(
        default=300_000,
        ge=1_000,
        description="Review view: map points first sent to a browser (voxel-downsampled to this).",
    )
    viewer_detail_points: int = Field(
        default=2_000_000,
        ge=1_000,
        description="Review view: most points 'Full detail' sends (the region around the selection "
        "when the map has more).",
    )
    viewer_poll_s: float = Field(
        default=1.0, gt=0, description="Review view: how often it checks the database for changes."
    )
    secret_key: str | None = Field(
        default=None, description="Overrides the key stored in <data_dir>/secret_key.", repr=False
    )

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, value: Path) -> Path:
        return value.expanduser().absolute()

    @property
    def resolved_database_url(self) -> str:
        """The database URL, defaulting to ``sqlite:///<data_dir>/arborist.db``."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_dir / DATABASE_FILE}"

    @property
    def sequences_dir(self) -> Path:
        return self.data_dir / "sequences"

    @property
    def allowed_import_roots(self) -> list[Path]:
        """Resolved folders that API-launched ingests may read from."""
        roots = self.import_roots or [self.data_dir / "incoming"]
        return [Path(r).expanduser().resolve() for r in roots]

    @property
    def exports_dir(self) -> Path:
        return self.data_dir / "exports"

    @property
    def allowed_export_roots(self) -> list[Path]:
        """Resolved folders exports may be written into; the first is the default."""
        roots = self.export_roots or [self.exports_dir]
        return [Path(r).expanduser().resolve() for r in roots]

    @property
    def ingest_limits(self) -> IngestLimits:
        """The ingest limits of these settings."""
        return IngestLimits(
            max_points_per_frame=self.max_points_per_frame,
            max_recording_bytes=self.max_recording_bytes,
        )

    @property
    def models_dir(self) -> Path:
        return self.data_dir / "models"

    def prepare(self) -> None:
        """Create the data directory layout (idempotent)."""
        for path in (self.data_dir, self.sequences_dir, self.exports_dir, self.models_dir):
            path.mkdir(parents=True, exist_ok=True)
        for root in self.export_roots:  # configured by an admin: created like the default one
            Path(root).expanduser().mkdir(parents=True, exist_ok=True)

    def load_secret_key(self) -> str:
        """The secret key: from the settings, or from ``<data_dir>/secret_key``, created on first run.

        The file is created with mode 0600 and never overwritten; there is no literal default.
        """
        if self.secret_key:
            return self.secret_key
        self.data_dir.mkdir(parents=True, exist_ok=True)
        path = self.data_dir / SECRET_KEY_FILE
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        except FileExistsError:
            key = path.read_text().strip()
            if len(key) < 32:
                raise ValueError(f"{path}: secret key is shorter than 32 characters") from None
            return key
        key = secrets.token_urlsafe(48)
        with os.fdopen(fd, "w") as handle:
            handle.write(key + "\n")
        return key


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Settings built from the environment, once per process."""
    return Settings()
