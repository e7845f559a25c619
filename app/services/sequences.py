"""Sequences: registration, listing, deletion. Their arrays live under ``<data_dir>/sequences/<id>``."""

from __future__ import annotations

import shutil
from pathlib import Path

from sqlalchemy.exc import IntegrityError
from sqlmodel import Session, col, select

from app.models import Frame, Job, JobStatus, Sequence, SequenceCreate, SequenceUpdate, utcnow
from app.services import audit
from app.services.errors import Conflict, InvalidInput, NotFound


def storage_path(data_dir: Path, sequence: Sequence) -> Path:
    """Absolute directory of a sequence's arrays."""
    return data_dir / sequence.storage_dir


def create_sequence(
    session: Session,
    *,
    data: SequenceCreate,
    data_dir: Path,
    actor_id: int | None,
    source_format: str = "",
) -> Sequence:
    """Register a sequence (no frames yet) and create its storage directory. Commits."""
    if data.name.startswith("."):
        raise InvalidInput("invalid sequence: name: must not start with '.'")
    if session.exec(select(Sequence).where(Sequence.name == data.name)).first() is not None:
        raise Conflict(f"a sequence named {data.name!r} already exists")
    sequence = Sequence.model_validate(
        data, update={"created_by_id": actor_id, "source_format": source_format}
    )
    session.add(sequence)
    try:
        session.flush()
    except IntegrityError as exc:
        session.rollback()
        raise Conflict(f"a sequence named {data.name!r} already exists") from exc
    sequence.storage_dir = f"sequences/{sequence.id}"
    storage_path(data_dir, sequence).mkdir(parents=True, exist_ok=True)
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.create",
        object_type="sequence",
        object_id=sequence.id,
        after={"name": sequence.name, "source": sequence.source},
    )
    session.commit()
    session.refresh(sequence)
    return sequence


def get_sequence(session: Session, *, sequence_id: int) -> Sequence:
    sequence = session.get(Sequence, sequence_id)
    if sequence is None:
        raise NotFound(f"sequence {sequence_id} not found")
    return sequence


def list_sequences(session: Session, *, limit: int = 500, offset: int = 0) -> list[Sequence]:
    query = select(Sequence).order_by(col(Sequence.id)).offset(offset).limit(limit)
    return list(session.exec(query))


def update_sequence(
    session: Session, *, sequence_id: int, data: SequenceUpdate, actor_id: int | None
) -> Sequence:
    sequence = get_sequence(session, sequence_id=sequence_id)
    before = {"description": sequence.description}
    changes = data.model_dump(exclude_unset=True)
    nulls = sorted(key for key, value in changes.items() if value is None)
    if nulls:
        raise InvalidInput(f"{', '.join(nulls)}: may not be null (send a string)")
    for key, value in changes.items():
        setattr(sequence, key, value)
    sequence.updated_at = utcnow()
    session.add(sequence)
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.update",
        object_type="sequence",
        object_id=sequence_id,
        before=before,
        after=changes,
    )
    session.commit()
    session.refresh(sequence)
    return sequence


def delete_sequence(
    session: Session, *, sequence_id: int, data_dir: Path, actor_id: int | None
) -> None:
    """Delete a sequence, its frames, clusters and stored arrays. Commits, then removes files.

    Raises
    ------
    Conflict
        A queued or running job uses the sequence (cancel it, or wait for it, first).
    """
    sequence = get_sequence(session, sequence_id=sequence_id)
    users = active_jobs_using(session, sequence=sequence)
    if users:
        ids = ", ".join(str(job.id) for job in users)
        raise Conflict(
            f"sequence {sequence.name!r} is used by queued or running job(s) {ids}; "
            "cancel them or wait for them to finish"
        )
    directory = storage_path(data_dir, sequence) if sequence.storage_dir else None
    audit.record(
        session,
        user_id=actor_id,
        action="sequence.delete",
        object_type="sequence",
        object_id=sequence_id,
        before={"name": sequence.name, "frame_count": sequence.frame_count},
    )
    session.delete(sequence)
    session.commit()
    if directory is not None and directory.is_dir():
        shutil.rmtree(directory, ignore_errors=True)


def list_frames(
    session: Session, *, sequence_id: int, limit: int = 1000, offset: int = 0
) -> list[Frame]:
    get_sequence(session, sequence_id=sequence_id)
    query = (
        select(Frame)
        .where(Frame.sequence_id == sequence_id)
        .order_by(col(Frame.index))
        .offset(offset)
        .limit(limit)
    )
    return list(session.exec(query))


MAP_ONLY_FORMAT = "map"
"""``Sequence.source_format`` of a map-only recording (a cloud file without camera frames)."""


def is_map_only(sequence: Sequence) -> bool:
    """True for a map-only recording: its map is the ingested cloud and it has no frames."""
    return sequence.source_format == MAP_ONLY_FORMAT


def require_frames(sequence: Sequence, *, command: str) -> None:
    """InvalidInput, in one sentence, when ``command`` needs camera frames and the sequence is a
    map-only recording (other sequences are checked by the commands themselves)."""
    if is_map_only(sequence):
        raise InvalidInput(
            f"{command} needs camera frames, and {sequence.name!r} is a map-only recording "
            "without them: cluster it, review it and export its trees with `arborist treemap`"
        )


def get_sequence_by_name(session: Session, *, name: str) -> Sequence:
    sequence = session.exec(select(Sequence).where(Sequence.name == name)).first()
    if sequence is None:
        raise NotFound(f"no sequence named {name!r}")
    return sequence


def active_jobs_using(session: Session, *, sequence: Sequence) -> list[Job]:
    """Queued and running jobs that name ``sequence`` (by id, or by name as exports do)."""
    active = session.exec(
        select(Job).where(col(Job.status).in_([JobStatus.queued, JobStatus.running]))
    ).all()
    return [job for job in active if _uses(job, sequence)]


def _uses(job: Job, sequence: Sequence) -> bool:
    if job.sequence_id is not None and job.sequence_id == sequence.id:
        return True
    params = job.params if isinstance(job.params, dict) else {}
    if params.get("sequence_id") == sequence.id:
        return True
    names: list[object] = []
    for key in ("sequences", "val_sequences"):
        value = params.get(key)
        if isinstance(value, list):
            names.extend(value)
    return sequence.name in names
