"""Decoding ``sensor_msgs/msg/PointCloud2`` messages into camera-frame frames."""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.io.sequence.folder import Frame

__all__ = ["decode_pointcloud2"]

_COLOR_FIELDS = ("rgb", "rgba")


def decode_pointcloud2(msg: Any) -> Frame:
    """Decode a ``sensor_msgs/msg/PointCloud2`` message into a camera-frame :class:`Frame`.

    Parameters
    ----------
    msg : PointCloud2
        A deserialized message. Fields ``x y z`` (float32 or float64) are read by offset using
        ``point_step`` and ``row_step`` and the ``is_bigendian`` flag; a packed ``rgb`` or
        ``rgba`` field (float32 or uint32, ``0x00RRGGBB``) becomes colours. NaN points are kept
        whatever ``is_dense`` says.

    Returns
    -------
    Frame
        ``points`` float32 of shape (height, width, 3) for an organized cloud (height > 1),
        else (width, 3); ``colors`` uint8 of the same shape, or None.

    Raises
    ------
    ValueError
        Missing or non-float ``x y z`` fields, or sizes and offsets that do not fit the data.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [name for name in ("x", "y", "z") if name not in fields]
    if missing:
        raise ValueError(
            f"PointCloud2 has no field(s) {', '.join(missing)} (fields: "
            f"{', '.join(fields) or 'none'})"
        )
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = ["x", "y", "z"], [], []
    for name in names:
        kind = {7: "f4", 8: "f8"}.get(int(fields[name].datatype))
        if kind is None:
            raise ValueError(f"PointCloud2 field {name!r} must be float32 or float64")
        formats.append(order + kind)
        offsets.append(int(fields[name].offset))
    color = next((fields[n] for n in _COLOR_FIELDS if n in fields), None)
    has_color = color is not None and int(color.datatype) in (5, 6, 7)  # int32, uint32, float32
    if color is not None and has_color:
        names.append("rgb")
        formats.append(order + "u4")  # reinterpret the packed float's bits
        offsets.append(int(color.offset))
    if any(o + np.dtype(f).itemsize > point_step for o, f in zip(offsets, formats, strict=True)):
        raise ValueError(f"PointCloud2 field offsets do not fit point_step {point_step}")
    if height > 1 and row_step < width * point_step:
        raise ValueError(f"PointCloud2 row_step {row_step} < width {width} x point_step")
    data = np.ascontiguousarray(np.asarray(msg.data, dtype=np.uint8))
    needed = (height - 1) * row_step + width * point_step if height and width else 0
    if len(data) < needed:
        raise ValueError(
            f"PointCloud2 data has {len(data)} bytes, {height} x {width} need {needed}"
        )
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    rows = np.ndarray(
        (height, width), dtype=dtype, buffer=data, strides=(max(row_step, 1), point_step)
    )
    points = np.stack([rows["x"], rows["y"], rows["z"]], axis=-1).astype(np.float32)
    colors = None
    if has_color:
        packed = rows["rgb"].astype(np.uint32)
        colors = np.stack([(packed >> s) & 0xFF for s in (16, 8, 0)], axis=-1).astype(np.uint8)
    if height <= 1:
        points = points.reshape(-1, 3)
        colors = colors.reshape(-1, 3) if colors is not None else None
    return Frame(points=points, colors=colors)
