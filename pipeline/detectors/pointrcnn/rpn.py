"""Stage 1: per-point foreground segmentation and bin-based trunk proposals.

Every point gets a foreground logit and, when it is foreground, proposes the trunk it belongs to:

- x and y of the trunk centre relative to the point, as a bin over ``[-loc_scope_m, loc_scope_m)``
  (``loc_bins`` bins of ``loc_bin_m``; cross-entropy) plus a residual within the bin, in bin
  units (smooth L1, only the true bin's residual is trained);
- ``z_bottom_m`` as a residual from the training set's mean trunk bottom, metres (smooth L1);
- diameter and height as relative residuals ``d / mean_d - 1`` and ``h / mean_h - 1`` from the
  training set's mean size (:class:`~pipeline.detectors.family.DatasetStats`; never car sizes).

Trunks are upright: there is no heading bin or residual (yaw is always 0).

Foreground points are those inside a label's box; points inside the box grown by
``foreground_enlarge_m`` but outside the box are ignored by the segmentation loss. The
segmentation loss is the sigmoid focal loss (Lin et al. 2017) normalised by the number of
foreground points.

Proposals: every point with foreground probability ``>= rpn_score_threshold`` proposes its box;
of the boxes whose centres fall in one ``proposal_cell_m`` BEV cell only the highest-scoring one
is kept (hundreds of points of one trunk propose nearly the same box: without this the
``rpn_pre_nms`` best points could all belong to a few trunks and hide the others); the
``rpn_pre_nms`` best of those go through BEV NMS, at most ``rpn_post_nms`` are kept per frame.

Shapes: ``B`` frames, ``N`` points, ``C`` backbone channels, ``nb`` = ``config.loc_bins``;
the regression output has ``4 * nb + 3`` channels laid out as ``[x_bin, x_res, y_bin, y_res]``
(``nb`` each) then ``[z_bottom, diameter, height]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from pipeline.detectors.pointrcnn.backbone import norm_layer
from pipeline.detectors.pointrcnn.boxes import bev_nms, points_in_trunks
from pipeline.detectors.pointrcnn.config import PointRCNNConfig

__all__ = [
    "RPNHead",
    "best_per_cell",
    "decode_boxes",
    "encode_targets",
    "focal_loss",
    "point_targets",
    "proposals",
    "regression_loss",
]


def _head(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv1d(c_in, c_in, 1, bias=False), norm_layer(c_in), nn.ReLU(inplace=True),
        nn.Conv1d(c_in, c_out, 1),
    )  # fmt: skip


class RPNHead(nn.Module):
    """Segmentation and box regression heads on per-point features (B, C, N)."""

    def __init__(self, in_channels: int, loc_bins: int) -> None:
        super().__init__()
        self.seg = _head(in_channels, 1)
        self.reg = _head(in_channels, 4 * loc_bins + 3)
        # Start from a foreground prior of 1 %, as focal-loss detectors do.
        last = self.seg[-1]
        assert isinstance(last, nn.Conv1d) and last.bias is not None
        nn.init.constant_(last.bias, -4.6)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> foreground logits (B, N), regression (B, N, 4 * nb + 3)."""
        return self.seg(features).squeeze(1), self.reg(features).transpose(1, 2)


def point_targets(
    xyz: torch.Tensor, trunks: torch.Tensor, n_trunks: torch.Tensor, enlarge_m: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Segmentation labels and the trunk of every point.

    Parameters
    ----------
    xyz : Tensor of shape (B, N, 3)
    trunks : Tensor of shape (B, T, 5)
        Labels, padded; only the first ``n_trunks[b]`` rows of frame ``b`` are real.
    n_trunks : Tensor of shape (B,), int64
    enlarge_m : float
        Ignore margin around each box, metres.

    Returns
    -------
    labels : Tensor of shape (B, N), int64
        1 foreground, 0 background, -1 ignored.
    point_trunk : Tensor of shape (B, N, 5)
        The trunk each foreground point lies in (the first one if several); zeros elsewhere.
    """
    real = torch.arange(trunks.shape[1], device=xyz.device)[None, :] < n_trunks[:, None]
    inside = points_in_trunks(xyz, trunks) & real[:, None, :]
    near = points_in_trunks(xyz, trunks, enlarge_m) & real[:, None, :]
    labels = torch.zeros(xyz.shape[:2], dtype=torch.long, device=xyz.device)
    labels[near.any(-1)] = -1
    fg = inside.any(-1)
    labels[fg] = 1
    first = inside.to(torch.uint8).argmax(-1)  # (B, N)
    point_trunk = torch.gather(trunks, 1, first.unsqueeze(-1).expand(-1, -1, 5))
    return labels, point_trunk * fg.unsqueeze(-1)


def encode_targets(
    xyz: torch.Tensor, trunks: torch.Tensor, means: torch.Tensor, config: PointRCNNConfig
) -> dict[str, torch.Tensor]:
    """Bin and residual targets of trunks ``(..., 5)`` seen from points ``(..., 3)``.

    ``means`` is ``[mean_diameter_m, mean_height_m, mean_z_bottom_m]``. Returns ``x_bin``,
    ``y_bin`` (int64) and ``x_res``, ``y_res``, ``z_res``, ``d_res``, ``h_res`` (float), each
    of the leading shape.
    """
    scope, size, nb = config.loc_scope_m, config.loc_bin_m, config.loc_bins
    out: dict[str, torch.Tensor] = {}
    for axis, name in ((0, "x"), (1, "y")):
        shift = (trunks[..., axis] - xyz[..., axis] + scope).clamp(0, 2 * scope - 1e-4)
        bins = torch.floor(shift / size).clamp(0, nb - 1)
        out[f"{name}_bin"] = bins.long()
        out[f"{name}_res"] = (shift - (bins + 0.5) * size) / size
    out["z_res"] = trunks[..., 2] - means[2]
    out["d_res"] = trunks[..., 3] / means[0] - 1
    out["h_res"] = trunks[..., 4] / means[1] - 1
    return out


def decode_boxes(
    xyz: torch.Tensor, reg: torch.Tensor, means: torch.Tensor, config: PointRCNNConfig
) -> torch.Tensor:
    """Trunks ``(..., 5)`` proposed by points ``(..., 3)`` from their regression ``(..., 4nb+3)``."""
    scope, size, nb = config.loc_scope_m, config.loc_bin_m, config.loc_bins
    centre = []
    for axis, start in ((0, 0), (1, 2 * nb)):
        bins = reg[..., start : start + nb].argmax(-1, keepdim=True)
        res = torch.gather(reg[..., start + nb : start + 2 * nb], -1, bins).squeeze(-1)
        shift = (bins.squeeze(-1).to(reg.dtype) + 0.5 + res) * size
        centre.append(xyz[..., axis] + shift - scope)
    z_bottom = means[2] + reg[..., 4 * nb]
    diameter = (means[0] * (1 + reg[..., 4 * nb + 1])).clamp(min=0.01)
    height = (means[1] * (1 + reg[..., 4 * nb + 2])).clamp(min=0.01)
    return torch.stack([centre[0], centre[1], z_bottom, diameter, height], dim=-1)


def focal_loss(
    logits: torch.Tensor, labels: torch.Tensor, alpha: float, gamma: float
) -> torch.Tensor:
    """Sigmoid focal loss summed over labelled points / number of foreground points (>= 1)."""
    valid = labels >= 0
    target = (labels == 1).to(logits.dtype)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p = torch.sigmoid(logits)
    p_true = target * p + (1 - target) * (1 - p)
    weight = (target * alpha + (1 - target) * (1 - alpha)) * (1 - p_true).pow(gamma)
    loss = (weight * ce * valid).sum()
    return loss / (labels == 1).sum().clamp(min=1).to(logits.dtype)


def regression_loss(
    reg: torch.Tensor,
    xyz: torch.Tensor,
    point_trunk: torch.Tensor,
    foreground: torch.Tensor,
    means: torch.Tensor,
    config: PointRCNNConfig,
) -> dict[str, torch.Tensor]:
    """Stage 1 box losses over foreground points: ``rpn_bin``, ``rpn_res``, ``rpn_size``.

    ``reg`` (B, N, 4nb+3), ``xyz`` (B, N, 3), ``point_trunk`` (B, N, 5), ``foreground``
    (B, N) bool. Each term is a mean over foreground points (0 when there are none).
    """
    nb = config.loc_bins
    r, p, t = reg[foreground], xyz[foreground], point_trunk[foreground]
    if r.shape[0] == 0:
        zero = reg.sum() * 0
        return {"rpn_bin": zero, "rpn_res": zero, "rpn_size": zero}
    target = encode_targets(p, t, means, config)
    bin_loss = F.cross_entropy(r[:, :nb], target["x_bin"]) + F.cross_entropy(
        r[:, 2 * nb : 3 * nb], target["y_bin"]
    )
    x_res = torch.gather(r[:, nb : 2 * nb], 1, target["x_bin"][:, None]).squeeze(1)
    y_res = torch.gather(r[:, 3 * nb : 4 * nb], 1, target["y_bin"][:, None]).squeeze(1)
    res_loss = F.smooth_l1_loss(x_res, target["x_res"]) + F.smooth_l1_loss(y_res, target["y_res"])
    size_pred = r[:, 4 * nb : 4 * nb + 3]
    size_target = torch.stack([target["z_res"], target["d_res"], target["h_res"]], dim=1)
    size_loss = F.smooth_l1_loss(size_pred, size_target, reduction="none").sum(1).mean()
    return {"rpn_bin": bin_loss, "rpn_res": res_loss, "rpn_size": size_loss}


def best_per_cell(centres_xy: torch.Tensor, scores: torch.Tensor, cell_m: float) -> torch.Tensor:
    """Indices of the highest-scoring row per ``cell_m`` BEV cell, by decreasing score.

    ``centres_xy`` (K, 2) metres, ``scores`` (K,). Ties within a cell: the lower index.
    """
    if len(scores) == 0:
        return torch.zeros(0, dtype=torch.long, device=scores.device)
    cells = torch.floor(centres_xy / cell_m).long()
    cells = cells - cells.amin(dim=0)
    key = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    by_score = torch.sort(scores, descending=True, stable=True).indices
    grouped = by_score[torch.sort(key[by_score], stable=True).indices]  # by cell, then score
    first = torch.ones(len(grouped), dtype=torch.bool, device=scores.device)
    first[1:] = key[grouped[1:]] != key[grouped[:-1]]
    winners = grouped[first]
    return winners[torch.sort(scores[winners], descending=True, stable=True).indices]


@torch.no_grad()
def proposals(
    xyz: torch.Tensor,
    logits: torch.Tensor,
    reg: torch.Tensor,
    means: torch.Tensor,
    config: PointRCNNConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stage 1 proposals per frame after BEV NMS.

    Returns ``trunks`` (B, P, 5), ``scores`` (B, P) (foreground probability) and ``valid``
    (B, P) bool with ``P = rpn_post_nms``; invalid rows are zeros.
    """
    batch = xyz.shape[0]
    size = config.rpn_post_nms
    out = torch.zeros(batch, size, 5, dtype=xyz.dtype, device=xyz.device)
    out_scores = torch.zeros(batch, size, dtype=xyz.dtype, device=xyz.device)
    valid = torch.zeros(batch, size, dtype=torch.bool, device=xyz.device)
    prob = torch.sigmoid(logits)
    for b in range(batch):  # over frames of the batch
        candidates = torch.nonzero(prob[b] >= config.rpn_score_threshold).squeeze(1)
        if candidates.numel() == 0:
            continue
        boxes = decode_boxes(xyz[b, candidates], reg[b, candidates], means, config)
        best = best_per_cell(boxes[:, :2], prob[b, candidates], config.proposal_cell_m)
        best = best[: config.rpn_pre_nms]  # by decreasing score
        top, boxes = candidates[best], boxes[best]
        keep = bev_nms(boxes, prob[b, top], config.nms_iou,
                       min_side_m=config.nms_min_side_m, max_keep=size)  # fmt: skip
        out[b, : len(keep)] = boxes[keep]
        out_scores[b, : len(keep)] = prob[b, top][keep]
        valid[b, : len(keep)] = True
    return out, out_scores, valid
