"""Ingest a recording as a new sequence: all or nothing.

Frames are written into a hidden staging store (``sequences/.incoming-<token>``); only when every frame
is stored are the Sequence and Frame rows added, the staging folder renamed to ``sequences/<id>`` and the
transaction committed. Any failure removes the staging folder and adds no row: the store is left exactly
as it was.
"""

from __future__ import annotations

import logging
import re
import shutil
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError
from sqlmodel import Session, select

from app.models import Frame, Job, Role, Sequence, SequenceCreate, SequenceStatus
from app.services import audit
from app.services import jobs as job_service
from app.services.errors import Conflict, InvalidInput, PermissionDenied
from app.services.inventory import InventorySpec, store_at_ingest
from pipeline.executor import Executor
from pipeline.ingest.confine import check_confined
from pipeline.ingest.limits import IngestLimits
from pipeline.ingest.open import open_source
from pipeline.ingest.run import IngestSummary, ingest_map, ingest_source
from pipeline.ingest.source import SequenceSource
from pipeline.io.formats.map_cloud import MapCloudSource
from pipeline.store.arraystore import ArrayStore
from pipeline.store.fence import check_fence
from pipeline.store.layout import MAP_POINTS_KEY

log = logging.getLogger(__name__)

MAX_TOKEN_CHARS = 16
"""Longest quoted piece of a recording's contents an error message may repeat."""
MAX_MESSAGE_CHARS = 400
_QUOTED = re.compile(r"(['\"])(.*?)\1")


def safe_message(exc: BaseException) -> str:
    """One line describing ``exc`` that repeats at most a short, escaped token of file contents.

    Readers' messages name the file and the problem; some quote the offending value (``got
    'abc'``) or, for YAML, a snippet of the file. Only the first line is kept, quoted tokens are
    cut to :data:`MAX_TOKEN_CHARS`, control and non-ASCII characters are escaped.
    """
    lines = str(exc).strip().splitlines()
    first = lines[0] if lines else type(exc).__name__

    def shorten(match: re.Match[str]) -> str:
        quote, inner = match.group(1), match.group(2)
        if len(inner) <= MAX_TOKEN_CHARS:
            return match.group(0)
        return f"{quote}{inner[:MAX_TOKEN_CHARS]}...{quote}"

    text = _QUOTED.sub(shorten, first)
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    text = "".join(c if c.isprintable() else f"\\x{ord(c):02x}" for c in text)
    if len(text) > MAX_MESSAGE_CHARS:
        text = text[:MAX_MESSAGE_CHARS] + "..."
    return text


ProgressCallback = Callable[[int, int], None]


def _validated_name(name: str, source: str, description: str) -> SequenceCreate:
    if name.startswith("."):  # "." and ".." above all: names stay usable as folder names
        raise InvalidInput("invalid sequence: name: must not start with '.'")
    try:
        return SequenceCreate(name=name, source=source, description=description)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise InvalidInput(f"invalid sequence: {problems}") from exc


def check_import_path(path: Path, allowed_roots: list[Path]) -> Path:
    """``path`` resolved, if it lies inside one of ``allowed_roots``; else PermissionDenied."""
    if "\x00" in str(path):
        raise InvalidInput("path: contains a NUL byte")
    resolved = Path(path).expanduser().resolve()
    for root in allowed_roots:
        if resolved == root or root in resolved.parents:
            return resolved
    allowed = ", ".join(str(r) for r in allowed_roots)
    raise PermissionDenied(f"{resolved} is outside the import folders ({allowed})")


def import_root_of(path: Path, allowed_roots: list[Path]) -> Path:
    """The import folder that holds ``path`` (checked with :func:`check_import_path`)."""
    resolved = check_import_path(path, allowed_roots)
    return next(r for r in allowed_roots if resolved == r or r in resolved.parents)


def open_recording(
    path: Path,
    fmt: str = "auto",
    options: Mapping[str, Any] | None = None,
    *,
    confine_to: Path | None = None,
    limits: IngestLimits | None = None,
) -> SequenceSource:
    """Open a recording; malformed input becomes InvalidInput naming the file and the problem.

    Every file of the recording must resolve inside ``confine_to`` (default: the recording folder
    itself, or the folder of a recording file): a symbolic link leading out is refused.
    """
    given = Path(path)
    if "\x00" in str(given):
        raise InvalidInput("path: contains a NUL byte")
    root, what = confine_to, "the import folder"
    if root is None:
        root = given.resolve() if given.is_dir() else given.resolve().parent
        what = "the sequence folder"
    try:
        check_confined(given, root, what=what)
        return open_source(given, fmt, options, limits=limits)
    except ValueError as exc:
        raise InvalidInput(safe_message(exc)) from exc


def ingest_sequence(
    session: Session,
    *,
    sequences_dir: Path,
    data_dir: Path,
    path: Path,
    name: str,
    fmt: str = "auto",
    options: Mapping[str, Any] | None = None,
    description: str = "",
    actor_id: int | None,
    executor: Executor | None = None,
    on_progress: ProgressCallback | None = None,
    allowed_roots: list[Path] | None = None,
    limits: IngestLimits | None = None,
    warnings: list[str] | None = None,
    inventory: InventorySpec | None = None,
) -> Sequence:
    """Ingest the recording at ``path`` as sequence ``name``. Commits once, at the end.

    A map-only recording (format ``map``: one LAS/LAZ/PLY/PCD cloud, or a folder with only a
    ``map.ply``) becomes a sequence without frames whose map is that cloud (copied into the
    store). A recording with frames and a ``map.ply`` gets the map copied too, for
    ``fuse --provided``. Optional files that cannot be used (a broken ``map.ply``) are left out
    with a warning, appended to ``warnings`` (and recorded in the audit event), never a refusal.
    ``inventory`` (optional) is a field inventory stored as the sequence's ground truth
    (:mod:`app.services.inventory`); a file that cannot be used is such a warning too.

    With ``allowed_roots`` (API-launched ingests) ``path`` must lie inside one of them and every
    file of the recording must resolve inside that folder; without (the CLI) every file must
    resolve inside the recording itself. ``limits`` (default :class:`IngestLimits`) bound points
    per frame, bytes per recording and coordinates.

    Raises
    ------
    Conflict
        A sequence with this name exists.
    InvalidInput
        The recording is malformed (the message names the file) or the name is invalid.
    """
    if "\x00" in str(path):
        raise InvalidInput("path: contains a NUL byte")
    data = _validated_name(name, str(Path(path).expanduser().resolve()), description)
    if session.exec(select(Sequence).where(Sequence.name == data.name)).first() is not None:
        raise Conflict(f"a sequence named {data.name!r} already exists")
    root = import_root_of(Path(path), allowed_roots) if allowed_roots is not None else None
    source = open_recording(path, fmt, options, confine_to=root, limits=limits)
    sequences_dir.mkdir(parents=True, exist_ok=True)
    staging = sequences_dir / f".incoming-{uuid.uuid4().hex}"
    final: Path | None = None
    try:
        try:
            if isinstance(source, MapCloudSource):
                summary = ingest_map(source, staging, limits=limits)
            else:
                summary = ingest_source(
                    source, staging, executor=executor, on_progress=on_progress, limits=limits
                )
        except ValueError as exc:
            raise InvalidInput(safe_message(exc)) from exc
        found = list(summary.warnings)
        if inventory is not None and allowed_roots is not None:
            try:
                check_import_path(Path(inventory.path), allowed_roots)
            except (InvalidInput, PermissionDenied) as exc:
                found.append(f"inventory left out: {exc.detail}")
                inventory = None
        if inventory is not None:
            store_at_ingest(staging, inventory, found)
        notes = [safe_message(ValueError(w)) for w in found]
        sequence = _add_rows(session, data, source, summary, actor_id, staging, notes)
        final = sequences_dir / str(sequence.id)
        if final.exists():  # left behind by a deleted sequence whose id SQLite reused
            shutil.move(
                str(final), str(sequences_dir / f".orphan-{sequence.id}-{uuid.uuid4().hex}")
            )
        check_fence()
        staging.rename(final)
        sequence.storage_dir = str(final.relative_to(data_dir))
        session.add(sequence)
        session.commit()
    except BaseException:
        session.rollback()
        shutil.rmtree(staging, ignore_errors=True)
        if final is not None and final.exists():
            shutil.rmtree(final, ignore_errors=True)
        raise
    session.refresh(sequence)
    log.info(
        "ingested %s: %d frames, %d points",
        sequence.name,
        summary.frame_count,
        summary.total_points,
    )
    for note in notes:
        log.warning("ingest of %s: %s", sequence.name, note)
    if warnings is not None:
        warnings.extend(notes)
    return sequence


def _add_rows(
    session: Session,
    data: SequenceCreate,
    source: SequenceSource,
    summary: IngestSummary,
    actor_id: int | None,
    staging: Path,
    notes: list[str],
) -> Sequence:
    calibration = {}
    if source.calibration is not None:
        c = source.calibration
        calibration = {
            "fx": c.fx_px, "fy": c.fy_px, "cx": c.cx_px, "cy": c.cy_px,
            "image_width": c.image_width_px, "image_height": c.image_height_px,
            "baseline": c.baseline_m,
        }  # fmt: skip
    sequence = Sequence.model_validate(
        data,
        update={
            "source_format": source.format,
            "calibration": calibration,
            "frame_count": summary.frame_count,
            "status": SequenceStatus.ready,
            "created_by_id": actor_id,
            **_map_columns(source, summary, staging),
        },
    )
    session.add(sequence)
    session.flush()
    if sequence.id is None:
        raise RuntimeError("sequence row without id")
    for stats in summary.frames:
        pose = source.poses[stats.index]
        session.add(
            Frame(
                sequence_id=sequence.id,
                index=stats.index,
                timestamp_s=float(source.timestamps_s[stats.index]),
                pose=[float(v) for v in pose.reshape(-1)],
                point_count=stats.point_count,
                has_image=False,
            )
        )
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.ingest",
        object_type="sequence",
        object_id=sequence.id,
        after={
            "name": sequence.name,
            "source": sequence.source,
            "format": source.format,
            "frames": summary.frame_count,
            "points": summary.total_points,
            "ground_truth": list(summary.ground_truth_files),
            "map_file": summary.map_file,
            "warnings": notes,
        },
    )
    return sequence


def _map_columns(source: SequenceSource, summary: IngestSummary, staging: Path) -> dict[str, Any]:
    """A map-only recording's map columns: it is ready to cluster without ``fuse``."""
    if not isinstance(source, MapCloudSource):
        return {}
    info = ArrayStore(staging).info(MAP_POINTS_KEY)
    return {
        "map_point_count": summary.map_points,
        "map_params": {
            "source": "map_file",
            "map_file": summary.map_file,
            "origin_m": list(summary.map_origin_m),
            "sha256": info.sha256,
        },
    }


def enqueue_ingest(
    session: Session,
    *,
    path: str,
    name: str,
    fmt: str,
    options: Mapping[str, Any] | None = None,
    description: str,
    allowed_roots: list[Path],
    actor_id: int | None,
    actor_role: Role | None,
    limits: IngestLimits | None = None,
    inventory: InventorySpec | None = None,
) -> Job:
    """Validate what can be checked cheaply (folder, name, structure, links, sizes from headers,
    an inventory's place inside the import folders), then queue the ingest job."""
    resolved = check_import_path(Path(path), allowed_roots)
    root = import_root_of(resolved, allowed_roots)
    data = _validated_name(name, str(resolved), description)
    if session.exec(select(Sequence).where(Sequence.name == data.name)).first() is not None:
        raise Conflict(f"a sequence named {data.name!r} already exists")
    source = open_recording(resolved, fmt, options, confine_to=root, limits=limits)
    preflight = getattr(source, "preflight", None)
    if callable(preflight):  # formats that can check every frame cheaply do so before queuing
        try:
            preflight()
        except ValueError as exc:
            raise InvalidInput(safe_message(exc)) from exc
    params: dict[str, Any] = {
        "path": str(resolved),
        "name": name,
        "format": fmt,
        "options": dict(options or {}),
        "description": description,
    }
    if inventory is not None:
        inventory_path = check_import_path(Path(inventory.path), allowed_roots)
        params["inventory"] = {**inventory.model_dump(), "path": str(inventory_path)}
    return job_service.enqueue(
        session,
        kind="sequence.ingest",
        params=params,
        actor_id=actor_id,
        actor_role=actor_role,
    )
