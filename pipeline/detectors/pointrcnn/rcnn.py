"""Stage 2: RoI point pooling, canonical transform, trunk refinement and confidence.

**Pooling.** For every proposal (RoI), the first ``roi_points`` points (in input order, which is
random: frames are shuffled when sampled) inside its box grown by ``roi_enlarge_m`` are pooled
with their backbone features and foreground probability; short RoIs repeat their points, empty
ones are marked.

**Canonical transform.** Pooled points are moved to the RoI's bottom centre and rotated about z
by minus the RoI's azimuth ``atan2(y, x)`` seen from the camera, so that canonical +x points away
from the camera. Trunks have no heading; the camera azimuth is the one direction that makes the
visible half-shell of a trunk look the same wherever it stands. Each point also carries its
horizontal range (scaled by ``1 / max_range_m``), as PointRCNN adds depth, since point density
falls with range.

**Refinement.** A small PointNet (shared MLP on local features merged with the backbone
features, max pool, one fully connected layer) outputs a confidence logit and a residual
``[dx', dy', dz_bottom, log(d / d_roi), log(h / h_roi)] / RESIDUAL_UNIT`` (canonical metres and
log ratios, in units of :data:`RESIDUAL_UNIT` so that errors of centimetres still get the steep
part of the smooth L1 loss).

**Targets.** Confidence is a classification target by BEV centre distance to the nearest label:
1 within ``rcnn_pos_distance_m``, 0 beyond ``rcnn_neg_distance_m``, ignored between (the
evaluation protocol also matches by centre distance; IoU of thin trunks punishes small centre
errors out of proportion). RoIs within ``rcnn_reg_distance_m`` regress onto that label.

Shapes: ``B`` frames, ``N`` points, ``C`` backbone channels, ``R`` RoIs per frame, ``S`` =
``roi_points``, ``T`` padded labels per frame.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from pipeline.detectors.pointrcnn import ops
from pipeline.detectors.pointrcnn.backbone import shared_mlp
from pipeline.detectors.pointrcnn.boxes import points_in_trunks
from pipeline.detectors.pointrcnn.config import PointRCNNConfig

__all__ = [
    "RCNNHead",
    "apply_refinement",
    "pool_rois",
    "rcnn_losses",
    "refinement_targets",
    "training_rois",
]


#: Unit of the refinement residuals (0.1 m, or a log ratio of 0.1).
RESIDUAL_UNIT = 0.1


def _rotation(rois: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """cos and sin of each RoI's azimuth, shapes (B, R)."""
    azimuth = torch.atan2(rois[..., 1], rois[..., 0])
    return torch.cos(azimuth), torch.sin(azimuth)


def pool_rois(
    xyz: torch.Tensor,
    features: torch.Tensor,
    fg_prob: torch.Tensor,
    rois: torch.Tensor,
    config: PointRCNNConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pool points of every RoI into its canonical frame.

    Parameters
    ----------
    xyz : (B, N, 3); features : (B, C, N); fg_prob : (B, N); rois : (B, R, 5)

    Returns
    -------
    local : Tensor of shape (B, 5, R, S)
        Canonical x y z (m), foreground probability, range / ``max_range_m``.
    pooled : Tensor of shape (B, C, R, S)
        Backbone features of the pooled points.
    nonempty : Tensor of shape (B, R), bool
        RoIs with at least one point.
    """
    batch, n_rois, _ = rois.shape
    with torch.no_grad():
        inside = points_in_trunks(xyz, rois, config.roi_enlarge_m).transpose(1, 2)  # (B, R, N)
        idx, count = ops.first_k_true(inside, config.roi_points)
    flat = idx.reshape(batch, -1)
    pts = ops.gather_points(xyz.transpose(1, 2).contiguous(), flat)  # (B, 3, R*S)
    pts = pts.reshape(batch, 3, n_rois, -1)
    rel = pts - rois[..., [0, 1, 2]].permute(0, 2, 1).unsqueeze(-1)
    c, s = (v.unsqueeze(-1) for v in _rotation(rois))  # (B, R, 1)
    canon_x = c * rel[:, 0] + s * rel[:, 1]
    canon_y = -s * rel[:, 0] + c * rel[:, 1]
    prob = ops.gather_points(fg_prob.unsqueeze(1), flat).reshape(batch, n_rois, -1)
    rng = torch.hypot(pts[:, 0], pts[:, 1]) / config.max_range_m
    local = torch.stack([canon_x, canon_y, rel[:, 2], prob, rng], dim=1)
    pooled = ops.gather_points(features, flat).reshape(batch, features.shape[1], n_rois, -1)
    nonempty = count > 0
    mask = nonempty[:, None, :, None].to(local.dtype)
    return local * mask, pooled * mask, nonempty


class RCNNHead(nn.Module):
    """Confidence and refinement from pooled RoI points (see the module docstring)."""

    def __init__(self, backbone_channels: int, config: PointRCNNConfig) -> None:
        super().__init__()
        self.local = shared_mlp([5, backbone_channels, backbone_channels])
        self.merge = shared_mlp([2 * backbone_channels, *config.rcnn_widths])
        self.fc = nn.Sequential(
            nn.Linear(config.rcnn_widths[-1], config.rcnn_fc), nn.ReLU(inplace=True)
        )
        self.cls = nn.Linear(config.rcnn_fc, 1)
        self.reg = nn.Linear(config.rcnn_fc, 5)

    def forward(
        self, local: torch.Tensor, pooled: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 5, R, S), (B, C, R, S) -> logits (B, R), residuals (B, R, 5)."""
        merged = self.merge(torch.cat([self.local(local), pooled], dim=1)).max(dim=-1).values
        hidden = self.fc(merged.transpose(1, 2))  # (B, R, F)
        return self.cls(hidden).squeeze(-1), self.reg(hidden)


def refinement_targets(
    rois: torch.Tensor, trunks: torch.Tensor, n_trunks: torch.Tensor, config: PointRCNNConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Confidence labels (B, R) (1, 0, or -1 ignored), residual targets (B, R, 5), regress mask."""
    real = torch.arange(trunks.shape[1], device=rois.device)[None, :] < n_trunks[:, None]
    d = torch.cdist(rois[..., :2], trunks[..., :2])  # (B, R, T)
    d = torch.where(real[:, None, :], d, torch.full_like(d, float("inf")))
    if trunks.shape[1] == 0:
        nearest_d = torch.full(rois.shape[:2], float("inf"), device=rois.device)
        nearest = torch.zeros(rois.shape[:2], dtype=torch.long, device=rois.device)
    else:
        nearest_d, nearest = d.min(dim=-1)
    labels = torch.full(rois.shape[:2], -1, dtype=torch.long, device=rois.device)
    labels[nearest_d <= config.rcnn_pos_distance_m] = 1
    labels[nearest_d > config.rcnn_neg_distance_m] = 0
    if trunks.shape[1] == 0:
        target_trunk = rois.clone()
    else:
        target_trunk = torch.gather(trunks, 1, nearest.unsqueeze(-1).expand(-1, -1, 5))
    c, s = _rotation(rois)
    dx, dy = target_trunk[..., 0] - rois[..., 0], target_trunk[..., 1] - rois[..., 1]
    residual = torch.stack(
        [
            c * dx + s * dy,
            -s * dx + c * dy,
            target_trunk[..., 2] - rois[..., 2],
            torch.log(target_trunk[..., 3].clamp(min=0.01) / rois[..., 3].clamp(min=0.01)),
            torch.log(target_trunk[..., 4].clamp(min=0.01) / rois[..., 4].clamp(min=0.01)),
        ],
        dim=-1,
    )
    return labels, residual / RESIDUAL_UNIT, nearest_d <= config.rcnn_reg_distance_m


def apply_refinement(rois: torch.Tensor, residual: torch.Tensor) -> torch.Tensor:
    """Refined trunks (..., 5) from RoIs (..., 5) and residuals (..., 5)."""
    c, s = _rotation(rois)
    residual = residual * RESIDUAL_UNIT
    dx = c * residual[..., 0] - s * residual[..., 1]
    dy = s * residual[..., 0] + c * residual[..., 1]
    return torch.stack(
        [
            rois[..., 0] + dx,
            rois[..., 1] + dy,
            rois[..., 2] + residual[..., 2],
            rois[..., 3].clamp(min=0.01) * torch.exp(residual[..., 3].clamp(max=3)),
            rois[..., 4].clamp(min=0.01) * torch.exp(residual[..., 4].clamp(max=3)),
        ],
        dim=-1,
    )


def rcnn_losses(
    logits: torch.Tensor,
    residual: torch.Tensor,
    labels: torch.Tensor,
    target: torch.Tensor,
    regress: torch.Tensor,
    nonempty: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """``rcnn_cls`` (BCE over labelled RoIs) and ``rcnn_reg`` (smooth L1 over regressed RoIs)."""
    valid = (labels >= 0) & nonempty
    if valid.any():
        cls = F.binary_cross_entropy_with_logits(logits[valid], labels[valid].to(logits.dtype))
    else:
        cls = logits.sum() * 0
    reg_mask = regress & nonempty
    if reg_mask.any():
        reg = F.smooth_l1_loss(residual[reg_mask], target[reg_mask], reduction="none").sum(1).mean()
    else:
        reg = residual.sum() * 0
    return {"rcnn_cls": cls, "rcnn_reg": reg}


@torch.no_grad()
def training_rois(
    xyz: torch.Tensor,
    trunks: torch.Tensor,
    n_trunks: torch.Tensor,
    proposed: torch.Tensor,
    proposed_valid: torch.Tensor,
    means: torch.Tensor,
    config: PointRCNNConfig,
) -> torch.Tensor:
    """The ``rcnn_rois_per_frame`` RoIs stage 2 trains on, shape (B, R, 5).

    Per frame: up to half are jittered labels (``rcnn_gt_jitter_per_tree`` copies of each,
    centre noise 0.15 m, z_bottom noise 0.1 m, size noise 10 % log-normal), then stage 1's
    proposals, then boxes of the mean size around random points of the frame (background and
    hard negatives). Uses the global torch RNG (the trainer seeds it).
    """
    batch, n_points, _ = xyz.shape
    size = config.rcnn_rois_per_frame
    out = torch.zeros(batch, size, 5, dtype=xyz.dtype, device=xyz.device)
    for b in range(batch):  # over frames of the batch
        parts = []
        labels = trunks[b, : int(n_trunks[b])]
        if len(labels) and config.rcnn_gt_jitter_per_tree:
            copies = labels.repeat(config.rcnn_gt_jitter_per_tree, 1)
            copies = copies[torch.randperm(len(copies), device=xyz.device)[: size // 2]]
            noise = torch.randn_like(copies)
            copies = torch.stack(
                [
                    copies[:, 0] + 0.15 * noise[:, 0],
                    copies[:, 1] + 0.15 * noise[:, 1],
                    copies[:, 2] + 0.1 * noise[:, 2],
                    copies[:, 3] * torch.exp(0.1 * noise[:, 3]),
                    copies[:, 4] * torch.exp(0.1 * noise[:, 4]),
                ],
                dim=1,
            )
            parts.append(copies)
        parts.append(proposed[b, proposed_valid[b]])
        have = sum(len(p) for p in parts)
        if have < size:
            pick = torch.randint(0, n_points, (size - have,), device=xyz.device)
            centre = xyz[b, pick, :2]
            mean_box = means[[2, 0, 1]].to(xyz.dtype).expand(len(pick), 3)  # z_bottom, d, h
            parts.append(torch.cat([centre, mean_box], dim=1))
        out[b] = torch.cat(parts)[:size]
    return out
