"""Files of a tracking run: the tree map as CSV, GeoJSON and PLY, the tracks as KITTI tracking.

Every file is written atomically (:func:`pipeline.store.atomic.write_atomic`): a reader sees the old
file or the complete new one. Coordinates are metres in the sequence's world frame (tree map) or
in each frame's camera frame (KITTI tracking, through :mod:`pipeline.geometry.boxes`).
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.geometry.boxes import to_kitti_upright
from pipeline.io.formats.kitti import KittiCalib, KittiLabel, format_label_line, label_from_box
from pipeline.store.atomic import write_atomic
from pipeline.tracking.sequence import TrackingResult
from pipeline.tracking.tree_map import TREE_MAP_COLUMNS, TreeMap

__all__ = [
    "kitti_tracking_lines",
    "write_kitti_tracking",
    "write_tree_map_csv",
    "write_tree_map_geojson",
    "write_tree_map_ply",
]


def _rows(tree_map: TreeMap) -> list[tuple[int, float, float, float, float, int, int, int]]:
    return [
        (int(i), float(x), float(y), float(d), float(s), int(n), int(a), int(b))
        for i, x, y, d, s, n, a, b in zip(
            tree_map.ids, tree_map.x_m, tree_map.y_m, tree_map.diameter_m,
            tree_map.diameter_sd_m, tree_map.observations, tree_map.first_frame,
            tree_map.last_frame, strict=True,
        )
    ]  # fmt: skip


def write_tree_map_csv(path: Path | str, tree_map: TreeMap) -> Path:
    """Write the tree map as CSV, one row per tree.

    Header ``id,x,y,diameter_m,diameter_sd_m,observations,first_frame,last_frame``; positions
    and diameters in metres with 6 decimals (micrometres), the rest integers.
    """
    lines = [",".join(TREE_MAP_COLUMNS)]
    lines += [
        f"{i},{x:.6f},{y:.6f},{d:.6f},{s:.6f},{n},{a},{b}"
        for i, x, y, d, s, n, a, b in _rows(tree_map)
    ]
    return write_atomic(Path(path), ("\n".join(lines) + "\n").encode())


def write_tree_map_geojson(path: Path | str, tree_map: TreeMap, crs: str | None = None) -> Path:
    """Write the tree map as a GeoJSON ``FeatureCollection`` of ``Point`` features.

    Each point is ``[x, y]`` of a tree in the sequence's world frame (metres) with the
    properties ``id``, ``diameter_m``, ``diameter_sd_m``, ``observations``, ``first_frame``,
    ``last_frame``. A ``"crs"`` member (``{"type": "name", "properties": {"name": crs}}``, e.g.
    ``crs="urn:ogc:def:crs:EPSG::32633"``) is written only when ``crs`` is given, for a recording
    whose world frame is a projected coordinate system; without it the coordinates are local.
    """
    if crs is not None and (not isinstance(crs, str) or not crs.strip()):
        raise ValueError(f"crs must be a non-empty string or None, got {crs!r}")
    features = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [x, y]},
            "properties": {
                "id": i,
                "diameter_m": d,
                "diameter_sd_m": s,
                "observations": n,
                "first_frame": a,
                "last_frame": b,
            },
        }
        for i, x, y, d, s, n, a, b in _rows(tree_map)
    ]
    doc: dict[str, object] = {"type": "FeatureCollection"}
    if crs is not None:
        doc["crs"] = {"type": "name", "properties": {"name": crs}}
    doc["features"] = features
    return write_atomic(Path(path), (json.dumps(doc, indent=1) + "\n").encode())


def write_tree_map_ply(path: Path | str, tree_map: TreeMap) -> Path:
    """Write the tree map as an ASCII PLY point cloud, one vertex per tree.

    Vertex properties: ``x y z`` (double, metres: the trunk centre at the mean detected bottom,
    world frame), ``diameter_m``, ``diameter_sd_m``, ``height_m`` (double, metres), ``id``,
    ``observations`` (int).
    """
    header = [
        "ply",
        "format ascii 1.0",
        "comment arborist tree map: trunk centres (world frame, metres)",
        f"element vertex {len(tree_map)}",
        "property double x",
        "property double y",
        "property double z",
        "property double diameter_m",
        "property double diameter_sd_m",
        "property double height_m",
        "property int id",
        "property int observations",
        "end_header",
    ]
    body = [
        f"{x:.6f} {y:.6f} {z:.6f} {d:.6f} {s:.6f} {h:.6f} {int(i)} {int(n)}"
        for x, y, z, d, s, h, i, n in zip(
            tree_map.x_m, tree_map.y_m, tree_map.z_bottom_m, tree_map.diameter_m,
            tree_map.diameter_sd_m, tree_map.height_m, tree_map.ids, tree_map.observations,
            strict=True,
        )
    ]  # fmt: skip
    return write_atomic(Path(path), ("\n".join(header + body) + "\n").encode())


def kitti_tracking_lines(
    result: TrackingResult,
    *,
    calib: KittiCalib | None = None,
    image_wh: tuple[int, int] | None = None,
    confirmed_only: bool = True,
) -> dict[int, list[str]]:
    """KITTI tracking lines per frame (see :func:`write_kitti_tracking`)."""
    if (calib is None) != (image_wh is None):
        raise ValueError("give both calib and image_wh (for the 2-D boxes) or neither")
    out: dict[int, list[str]] = {}
    for frame in result.frames:
        lines = []
        keep = frame.confirmed if confirmed_only else slice(None)
        ids = frame.track_ids[keep]
        for track_id, det in zip(ids, frame.detections(confirmed_only=confirmed_only), strict=True):
            box = det.to_box()
            label = None
            if calib is not None and image_wh is not None:
                label = label_from_box(box, calib, image_wh, "Tree", occluded=3, score=det.score,
                                       upright=True)  # fmt: skip
            if label is None:
                k = to_kitti_upright(box)
                label = KittiLabel(
                    type="Tree", truncated=-1.0, occluded=3, alpha=k.alpha,
                    bbox=(-1.0, -1.0, -1.0, -1.0), h=k.h, w=k.w, l=k.l, x=k.x, y=k.y, z=k.z,
                    ry=k.ry, score=det.score,
                )  # fmt: skip
            lines.append(f"{frame.frame} {int(track_id)} {format_label_line(label)}")
        out[frame.frame] = lines
    return out


def write_kitti_tracking(
    out_dir: Path | str,
    result: TrackingResult,
    *,
    calib: KittiCalib | None = None,
    image_wh: tuple[int, int] | None = None,
    confirmed_only: bool = True,
) -> tuple[Path, ...]:
    """Write ``out_dir/NNNNNN.txt`` for every tracked frame, one KITTI tracking line per track.

    A line is ``frame track_id Tree truncated occluded alpha x1 y1 x2 y2 h w l x y z ry score``:
    the track's trunk in that frame's camera frame as an upright KITTI box
    (:func:`pipeline.geometry.boxes.to_kitti_upright`: ``ry = 0``, ``h`` its height, ``w`` and
    ``l`` its diameter, ``x y z`` the bottom centre in the rectified camera frame) and the
    score of its last detection. ``occluded`` is always 3 (unknown).

    With ``calib`` (e.g. :func:`pipeline.io.formats.kitti.calib_from_intrinsics`) and ``image_wh`` the
    2-D box and ``truncated`` come from projecting the 3-D box into image 2
    (:func:`pipeline.io.formats.kitti.label_from_box`). Without them, and for a box that misses the
    image, the 2-D box is ``-1 -1 -1 -1`` and ``truncated`` is ``-1``: unknown.

    Parameters
    ----------
    out_dir : path-like
        Created if missing; existing files of the same names are replaced.
    result : TrackingResult
    calib : KittiCalib, optional
    image_wh : tuple of int, optional
        ``(width, height)`` of the image, pixels; with ``calib``.
    confirmed_only : bool, default=True
        Write only confirmed tracks (tentative ones too when False).

    Returns
    -------
    tuple of Path
        The files written, in frame order (a frame without tracks gets an empty file).
    """
    lines = kitti_tracking_lines(
        result, calib=calib, image_wh=image_wh, confirmed_only=confirmed_only
    )
    root = Path(out_dir)
    written = []
    for frame, frame_lines in lines.items():
        text = "".join(line + "\n" for line in frame_lines)
        written.append(write_atomic(root / f"{frame:06d}.txt", text.encode()))
    return tuple(written)
