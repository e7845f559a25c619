"""Point counts from file headers, for the ingest limits of every format (no point data read).

Each reader looks at a few hundred bytes: the ``element vertex`` line of a PLY header, the
``POINTS`` (or ``WIDTH`` x ``HEIGHT``) line of a PCD header, the point count of a LAS/LAZ header,
the width and height of an image (one point per pixel once depth or disparity is turned into
points), and ``height`` x ``width`` of a ``sensor_msgs/PointCloud2`` message. The ``check_*``
functions apply :class:`~pipeline.ingest.limits.IngestLimits` to a whole recording before its first
frame is read: points per frame and the bytes the stored arrays will take (float32 ``x y z``, plus
uint8 colours when the format may carry them).

Raises ``ValueError`` naming the file for a header that is missing, malformed or over the limits.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

from pipeline.ingest.limits import IngestLimits

__all__ = [
    "POINT_BYTES",
    "check_image_frames",
    "check_point_counts",
    "check_point_files",
    "image_pixel_count",
    "las_point_count",
    "pcd_point_count",
    "ply_point_count",
    "point_file_count",
]

POINT_BYTES = 12
"""Stored bytes of one point (three float32 coordinates)."""
COLOR_BYTES = 3
"""Stored bytes of one point's colour (three uint8)."""
MAX_HEADER_BYTES = 64 * 1024
"""A PLY or PCD header longer than this is refused as malformed."""


def _header_lines(path: Path, end: tuple[str, ...], magic: bytes = b"") -> list[str]:
    """ASCII header lines of ``path`` up to and including the first starting with ``end``.

    A file that does not start with ``magic`` is refused as not of its format.
    """
    try:
        with Path(path).open("rb") as handle:
            head = handle.read(MAX_HEADER_BYTES)
    except OSError as exc:
        raise ValueError(f"{path}: unreadable point file ({type(exc).__name__})") from None
    if not head.startswith(magic):
        raise ValueError(f"{path}: not a {Path(path).suffix[1:].upper()} file (wrong magic)")
    lines = []
    for raw in head.split(b"\n"):
        line = raw.decode("ascii", errors="replace").strip()
        lines.append(line)
        if line.split(" ", 1)[0] in end:
            return lines
    raise ValueError(f"{path}: no complete header in the first {MAX_HEADER_BYTES} bytes")


def _count(path: Path, text: str, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{path}: header {what} is not an integer") from None
    if value < 0:
        raise ValueError(f"{path}: header {what} is negative")
    return value


def ply_point_count(path: Path) -> int:
    """Vertices a PLY file declares (``element vertex N``)."""
    for line in _header_lines(path, ("end_header",), magic=b"ply"):
        parts = line.split()
        if len(parts) == 3 and parts[:2] == ["element", "vertex"]:
            return _count(path, parts[2], "vertex count")
    raise ValueError(f"{path}: PLY header declares no vertex element")


def pcd_point_count(path: Path) -> int:
    """Points a PCD file declares (``POINTS``, else ``WIDTH`` x ``HEIGHT``)."""
    fields: dict[str, str] = {}
    for line in _header_lines(path, ("DATA",)):
        parts = line.split()
        if len(parts) >= 2 and not line.startswith("#"):
            fields[parts[0].upper()] = parts[1]
    if "POINTS" in fields:
        return _count(path, fields["POINTS"], "POINTS")
    if "WIDTH" in fields and "HEIGHT" in fields:
        return _count(path, fields["WIDTH"], "WIDTH") * _count(path, fields["HEIGHT"], "HEIGHT")
    raise ValueError(f"{path}: PCD header has neither POINTS nor WIDTH and HEIGHT")


def las_point_count(path: Path) -> int:
    """Points a LAS or LAZ file declares (its public header block; no points are read)."""
    import laspy

    try:
        with laspy.open(str(path)) as reader:
            return int(reader.header.point_count)
    except (OSError, ValueError, laspy.errors.LaspyException) as exc:
        raise ValueError(f"{path}: not a readable LAS/LAZ file ({type(exc).__name__})") from None


def image_pixel_count(path: Path) -> int:
    """Width x height of an image, from its header (PNG, JPEG, TIFF, ...; nothing decoded)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as image:
            width, height = image.size
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise ValueError(f"{path}: unreadable image header ({type(exc).__name__})") from None
    return int(width) * int(height)


def point_file_count(path: Path) -> int:
    """Points of a ``.ply``, ``.pcd``, ``.las`` or ``.laz`` file, from its header."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        return ply_point_count(path)
    if suffix == ".pcd":
        return pcd_point_count(path)
    if suffix in (".las", ".laz"):
        return las_point_count(path)
    raise ValueError(f"{path}: no header reader for {suffix or 'files without a suffix'}")


def check_point_counts(
    root: Path | str,
    counts: Iterable[tuple[Path | str, int]],
    limits: IngestLimits,
    *,
    with_colors: bool,
) -> int:
    """Apply ``limits`` to ``(where, points)`` per frame; returns the bytes the frames will take.

    ``with_colors`` counts three colour bytes per point (the upper bound when a format may carry
    colours). ``ValueError`` naming the frame (points) or ``root`` (bytes) at the first excess.
    """
    per_point = POINT_BYTES + (COLOR_BYTES if with_colors else 0)
    total = 0
    for where, count in counts:
        limits.check_point_count(where, count)
        total += count * per_point
        limits.check_recording_bytes(root, total)
    return total


def check_point_files(root: Path, paths: Sequence[Path], limits: IngestLimits) -> int:
    """Headers of every per-frame point file against ``limits``; returns the bytes they will take."""
    return check_point_counts(
        root, ((p, point_file_count(p)) for p in paths), limits, with_colors=True
    )


def check_image_frames(
    root: Path, paths: Sequence[Path], limits: IngestLimits, *, with_colors: bool
) -> int:
    """Image headers (one point per pixel) against ``limits``; returns the bytes they will take."""
    return check_point_counts(
        root, ((p, image_pixel_count(p)) for p in paths), limits, with_colors=with_colors
    )
