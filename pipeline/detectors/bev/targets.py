"""Training targets of the BEV heads, their losses, and decoding head outputs into trunks.

On the output grid (cells of ``s = config.output_cell_m``; cell ``(i, j)`` covers
``x_min + i * s <= x < x_min + (i + 1) * s`` and ``-y_half + j * s <= y < ...``) a trunk at
``(x, y)`` has its *centre cell* ``(floor(u), floor(v))`` with ``u = (x - x_min) / s``,
``v = (y + y_half) / s``, and its targets there:

* heatmap: the largest over trunks of ``exp(-((i - ci)^2 + (j - cj)^2) / (2 sigma^2))``, exactly 1
  at each centre cell (CenterNet), ``sigma = max(sigma_min_cells, diameter / (2 s))``;
* offset: ``(u - floor(u), v - floor(v))`` in [0, 1);
* size: ``log(diameter / mean_diameter)``, ``log(height / mean_height)`` and
  ``z_bottom - mean_z_bottom`` (m), the means of the training split (:class:`DatasetStats`);
* mask: 1 at centre cells, where the offset and size losses apply.

Decoding inverts this: peaks of the heatmap (equal to their 3 x 3 max-pool and at least
``score_threshold``) are trunks at ``x = x_min + (i + offset_x) * s``, ``y = -y_half + (j +
offset_y) * s`` with the sizes of the peak cell. So a perfect output decodes to the trunks exactly
(up to float32 rounding) as long as no two share a centre cell. Trunks whose centre lies outside the
grid get no target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch
from torch.nn.functional import max_pool2d

from pipeline.detectors.base import TreeDetection
from pipeline.detectors.bev.config import BevConfig
from pipeline.detectors.family import DatasetStats

__all__ = ["bev_losses", "decode", "encode_targets"]

MIN_SIZE_M = 1e-3


def encode_targets(
    trees: Sequence[TreeDetection], config: BevConfig, stats: DatasetStats
) -> dict[str, npt.NDArray[np.float32]]:
    """Targets of one frame (module docstring).

    Returns
    -------
    dict
        ``heatmap`` (1, Ho, Wo), ``offset`` (2, Ho, Wo), ``size`` (3, Ho, Wo), ``mask``
        (1, Ho, Wo), float32, ``(Ho, Wo) = config.output_shape``.
    """
    ho, wo = config.output_shape
    s = config.output_cell_m
    heat = np.zeros((ho, wo), np.float32)
    offset = np.zeros((2, ho, wo), np.float32)
    size = np.zeros((3, ho, wo), np.float32)
    mask = np.zeros((ho, wo), np.float32)
    rows = np.array(
        [[t.x_m, t.y_m, t.diameter_m, t.height_m, t.z_bottom_m] for t in trees], np.float64
    ).reshape(-1, 5)
    u = (rows[:, 0] - config.x_min_m) / s
    v = (rows[:, 1] + config.y_half_width_m) / s
    ci, cj = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (ci >= 0) & (ci < ho) & (cj >= 0) & (cj < wo)
    rows, u, v, ci, cj = rows[inside], u[inside], v[inside], ci[inside], cj[inside]
    if len(rows):
        sigma = np.maximum(config.sigma_min_cells, rows[:, 2] / (2 * s))
        ii = np.arange(ho)[None, :, None]
        jj = np.arange(wo)[None, None, :]
        d2 = (ii - ci[:, None, None]) ** 2 + (jj - cj[:, None, None]) ** 2
        heat = np.exp(-d2 / (2 * sigma[:, None, None] ** 2)).max(axis=0).astype(np.float32)
        heat[ci, cj] = 1.0
        offset[0, ci, cj] = u - ci
        offset[1, ci, cj] = v - cj
        size[0, ci, cj] = np.log(np.maximum(rows[:, 2], MIN_SIZE_M) / stats.mean_diameter_m)
        size[1, ci, cj] = np.log(np.maximum(rows[:, 3], MIN_SIZE_M) / stats.mean_height_m)
        size[2, ci, cj] = rows[:, 4] - stats.mean_z_bottom_m
        mask[ci, cj] = 1.0
    return {"heatmap": heat[None], "offset": offset, "size": size, "mask": mask[None]}


def focal_loss(
    logits: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, alpha: float, beta: float
) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, summed and divided by the number of centres.

    ``logits``, ``target`` (Gaussian heatmap in [0, 1]) and ``mask`` (1 at centres) have shape
    (B, 1, Ho, Wo).
    """
    pred = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = -torch.log(pred) * (1 - pred) ** alpha * mask
    neg = -torch.log(1 - pred) * pred**alpha * (1 - target) ** beta * (1 - mask)
    return (pos.sum() + neg.sum()) / mask.sum().clamp(min=1.0)


def bev_losses(
    outputs: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], config: BevConfig
) -> dict[str, torch.Tensor]:
    """Loss terms ``heatmap``, ``offset``, ``size`` and their weighted sum ``total``.

    ``outputs`` hold ``heatmap`` logits (B, 1, Ho, Wo), ``offset`` (B, 2, Ho, Wo) and ``size``
    (B, 3, Ho, Wo); ``batch`` the targets of :func:`encode_targets`, stacked. The offset and size
    terms are L1 at the centre cells, averaged over centres.
    """
    mask = batch["mask"]
    centres = mask.sum().clamp(min=1.0)
    heat = focal_loss(
        outputs["heatmap"], batch["heatmap"], mask, config.focal_alpha, config.focal_beta
    )
    offset = ((outputs["offset"] - batch["offset"]).abs() * mask).sum() / centres
    size = ((outputs["size"] - batch["size"]).abs() * mask).sum() / centres
    total = heat + config.offset_weight * offset + config.size_weight * size
    return {"total": total, "heatmap": heat, "offset": offset, "size": size}


def decode(
    heatmap: torch.Tensor,
    offset: torch.Tensor,
    size: torch.Tensor,
    config: BevConfig,
    stats: DatasetStats,
) -> tuple[TreeDetection, ...]:
    """Trunks of one frame's head outputs, by decreasing score (module docstring).

    Parameters
    ----------
    heatmap : Tensor of shape (1, Ho, Wo)
        Probabilities (after the sigmoid).
    offset : Tensor of shape (2, Ho, Wo)
    size : Tensor of shape (3, Ho, Wo)
    """
    heat = heatmap.detach().float().cpu()
    peaks = (heat == max_pool2d(heat[None], 3, stride=1, padding=1)[0]) & (
        heat >= config.score_threshold
    )
    _, i, j = torch.nonzero(peaks, as_tuple=True)
    scores = heat[0, i, j]
    order = torch.argsort(scores, descending=True, stable=True)[: config.max_detections]
    i, j, scores = i[order], j[order], scores[order]
    off = offset.detach().float().cpu()[:, i, j].double()
    sz = size.detach().float().cpu()[:, i, j].double()
    s = config.output_cell_m
    x = config.x_min_m + (i.double() + off[0]) * s
    y = -config.y_half_width_m + (j.double() + off[1]) * s
    diameter = stats.mean_diameter_m * torch.exp(sz[0])
    height = stats.mean_height_m * torch.exp(sz[1])
    z_bottom = stats.mean_z_bottom_m + sz[2]
    out = []
    for k in range(len(scores)):
        values = (float(x[k]), float(y[k]), float(z_bottom[k]), float(diameter[k]),
                  float(height[k]), float(scores[k]))  # fmt: skip
        if all(math.isfinite(v) for v in values):
            out.append(TreeDetection(*values))
    return tuple(out)
