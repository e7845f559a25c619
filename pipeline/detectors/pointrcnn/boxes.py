"""Trunk boxes as tensors, point-in-box masks, bird's-eye-view IoU and NMS (pure torch).

A trunk row is ``[x_m, y_m, z_bottom_m, diameter_m, height_m]`` (the fields of
:class:`~pipeline.detectors.base.TreeDetection`, in the frame of its cloud); its box is the
upright, axis-aligned box ``|x - x_m| <= d/2``, ``|y - y_m| <= d/2``,
``z_bottom_m <= z <= z_bottom_m + height_m`` (trunks have no heading, so yaw is always 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from pipeline.detectors.base import TreeDetection

__all__ = ["TRUNK_FIELDS", "bev_iou", "bev_nms", "points_in_trunks", "trunk_rows"]

#: Columns of a trunk row tensor, shape (..., 5).
TRUNK_FIELDS = ("x_m", "y_m", "z_bottom_m", "diameter_m", "height_m")


def trunk_rows(trees: Sequence[TreeDetection]) -> torch.Tensor:
    """Trunk rows of detections, shape (T, 5), float32."""
    rows = [[t.x_m, t.y_m, t.z_bottom_m, t.diameter_m, t.height_m] for t in trees]
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, 5)


def points_in_trunks(
    xyz: torch.Tensor, trunks: torch.Tensor, enlarge_m: float = 0.0
) -> torch.Tensor:
    """Which points lie in which trunk box, each box grown by ``enlarge_m`` on every side.

    Parameters
    ----------
    xyz : Tensor of shape (..., N, 3)
    trunks : Tensor of shape (..., T, 5)
        Same leading shape as ``xyz``.
    enlarge_m : float
        Growth of every side (radius and both ends), metres.

    Returns
    -------
    Tensor of shape (..., N, T), bool (boundaries included).
    """
    p = xyz.unsqueeze(-2)  # (..., N, 1, 3)
    t = trunks.unsqueeze(-3)  # (..., 1, T, 5)
    half = t[..., 3] / 2 + enlarge_m
    inside_x = (p[..., 0] - t[..., 0]).abs() <= half
    inside_y = (p[..., 1] - t[..., 1]).abs() <= half
    inside_z = (p[..., 2] >= t[..., 2] - enlarge_m) & (
        p[..., 2] <= t[..., 2] + t[..., 4] + enlarge_m
    )
    return inside_x & inside_y & inside_z


def bev_iou(a: torch.Tensor, b: torch.Tensor, min_side_m: float = 0.0) -> torch.Tensor:
    """IoU of the BEV squares of trunks ``a`` (K, >=4) and ``b`` (L, >=4): shape (K, L).

    Each square has side ``max(diameter, min_side_m)`` (column 3), centred on columns 0 and 1.
    """
    sa = a[:, 3].clamp(min=min_side_m)
    sb = b[:, 3].clamp(min=min_side_m)
    lo_x = torch.maximum((a[:, 0] - sa / 2)[:, None], (b[:, 0] - sb / 2)[None, :])
    hi_x = torch.minimum((a[:, 0] + sa / 2)[:, None], (b[:, 0] + sb / 2)[None, :])
    lo_y = torch.maximum((a[:, 1] - sa / 2)[:, None], (b[:, 1] - sb / 2)[None, :])
    hi_y = torch.minimum((a[:, 1] + sa / 2)[:, None], (b[:, 1] + sb / 2)[None, :])
    inter = (hi_x - lo_x).clamp(min=0) * (hi_y - lo_y).clamp(min=0)
    union = (sa * sa)[:, None] + (sb * sb)[None, :] - inter
    return inter / union.clamp(min=1e-12)


def bev_nms(
    trunks: torch.Tensor,
    scores: torch.Tensor,
    iou_threshold: float,
    *,
    min_side_m: float = 0.0,
    max_keep: int | None = None,
) -> torch.Tensor:
    """Greedy non-maximum suppression on BEV squares.

    Boxes are visited by decreasing score (ties: lower index first); a box is kept unless its
    :func:`bev_iou` with an already kept box exceeds ``iou_threshold``.

    Parameters
    ----------
    trunks : Tensor of shape (K, >=4)
    scores : Tensor of shape (K,)
    iou_threshold : float
        In [0, 1].
    min_side_m : float
        See :func:`bev_iou`.
    max_keep : int, optional
        Stop after this many kept boxes.

    Returns
    -------
    Tensor of shape (k,), int64
        Indices of the kept boxes, by decreasing score.
    """
    if trunks.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=trunks.device)
    order = torch.sort(scores, descending=True, stable=True).indices
    overlaps = (bev_iou(trunks[order], trunks[order], min_side_m) > iou_threshold).cpu().numpy()
    suppressed = np.zeros(len(order), dtype=bool)
    kept: list[int] = []
    limit = len(order) if max_keep is None else max_keep
    for i in range(len(order)):  # over boxes (at most rpn_pre_nms), never over points
        if suppressed[i]:
            continue
        kept.append(i)
        if len(kept) >= limit:
            break
        suppressed |= overlaps[i]
    return order[torch.tensor(kept, dtype=torch.long, device=order.device)]
