"""PointNet++ backbone (Qi et al. 2017, single-scale grouping): per-point features of a cloud.

Set abstraction level ``l`` picks ``npoints[l]`` centres by farthest point sampling, groups up to
``nsamples[l]`` neighbours within ``radii_m[l]`` of each (ball query), runs a shared MLP on their
centre-relative coordinates and features and max-pools over the neighbours. Feature propagation
then carries the features back level by level to every input point, interpolating from the three
nearest points of the coarser level (inverse-distance weights) and concatenating the skip features
of the finer level, each step followed by a shared MLP.

Shapes: ``B`` clouds of ``N`` points; input features ``(B, C_in, N)`` (``C_in`` may be 0);
output ``(B, C_out, N)`` with ``C_out = fp_mlps[0][-1]``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

from pipeline.detectors.pointrcnn import ops

__all__ = [
    "FeaturePropagation", "PointNet2Backbone", "SetAbstraction", "norm_layer", "shared_mlp",
]  # fmt: skip


def norm_layer(channels: int) -> nn.GroupNorm:
    """Group normalisation (4 groups when ``channels`` allows, else 1), per frame.

    Not batch normalisation: its running statistics lag behind fast-changing weights in the
    short CPU trainings this detector gets (a few batches per epoch), so eval mode (which the
    validation and detection use) scored far worse than train mode on the same frames; group
    normalisation has no running statistics and behaves the same in both modes.
    """
    return nn.GroupNorm(4 if channels % 4 == 0 else 1, channels)


def shared_mlp(widths: Sequence[int], *, dims: int = 2) -> nn.Sequential:
    """1x1 convolutions with group norm and ReLU between ``widths[0] -> ... -> widths[-1]``."""
    conv = nn.Conv2d if dims == 2 else nn.Conv1d
    layers: list[nn.Module] = []
    for c_in, c_out in itertools.pairwise(widths):
        layers += [conv(c_in, c_out, kernel_size=1, bias=False), norm_layer(c_out),
                   nn.ReLU(inplace=True)]  # fmt: skip
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One set abstraction level.

    Parameters
    ----------
    n_centres : int
        Centres picked by farthest point sampling.
    radius_m : float
        Ball query radius, metres.
    n_neighbours : int
        Neighbours per centre.
    in_channels : int
        Feature channels of the input points (0 for coordinates only).
    widths : sequence of int
        Shared MLP widths after the input (``3 + in_channels``).
    """

    def __init__(
        self,
        n_centres: int,
        radius_m: float,
        n_neighbours: int,
        in_channels: int,
        widths: Sequence[int],
    ) -> None:
        super().__init__()
        self.n_centres = n_centres
        self.radius_m = radius_m
        self.n_neighbours = n_neighbours
        self.mlp = shared_mlp([3 + in_channels, *widths])
        self.out_channels = int(widths[-1])

    def forward(
        self, xyz: torch.Tensor, features: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3), (B, C, N) or None -> centres (B, M, 3), features (B, C_out, M)."""
        n_centres = min(self.n_centres, xyz.shape[1])
        with torch.no_grad():
            pick = ops.farthest_point_sample(xyz, n_centres)
            centres = torch.gather(xyz, 1, pick.unsqueeze(-1).expand(-1, -1, 3))
            idx, _ = ops.ball_query(xyz, centres, self.radius_m, self.n_neighbours)
        rel = ops.group_points(xyz.transpose(1, 2).contiguous(), idx)  # (B, 3, M, K)
        rel = (rel - centres.transpose(1, 2).unsqueeze(-1)) / self.radius_m
        grouped = rel if features is None else torch.cat([rel, ops.group_points(features, idx)], 1)
        return centres, self.mlp(grouped).max(dim=-1).values


class FeaturePropagation(nn.Module):
    """Interpolate coarse features onto finer points, concatenate skip features, shared MLP."""

    def __init__(self, in_channels: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.mlp = shared_mlp([in_channels, *widths], dims=1)
        self.out_channels = int(widths[-1])

    def forward(
        self,
        fine_xyz: torch.Tensor,
        coarse_xyz: torch.Tensor,
        fine_features: torch.Tensor | None,
        coarse_features: torch.Tensor,
    ) -> torch.Tensor:
        """(B, N, 3), (B, M, 3), (B, C1, N) or None, (B, C2, M) -> (B, C_out, N)."""
        if coarse_xyz.shape[1] >= 3:
            with torch.no_grad():
                d2, idx = ops.three_nn(fine_xyz, coarse_xyz)
                weights = 1.0 / (d2 + 1e-8)
                weights = weights / weights.sum(dim=-1, keepdim=True)
            up = ops.three_interpolate(coarse_features, idx, weights)
        else:  # too few coarse points to interpolate from: their mean
            up = coarse_features.mean(dim=-1, keepdim=True).expand(-1, -1, fine_xyz.shape[1])
        merged = up if fine_features is None else torch.cat([up, fine_features], dim=1)
        return self.mlp(merged)


class PointNet2Backbone(nn.Module):
    """Set abstraction levels, then feature propagation back to every input point.

    Parameters
    ----------
    in_channels : int
        Extra per-point input channels besides x y z (0 or 1 for intensity).
    npoints, radii_m, nsamples : sequences of equal length L
        Per level: centres, ball radius (metres), neighbours.
    sa_mlps : sequence of L sequences of int
        Shared MLP widths of each level.
    fp_mlps : sequence of L sequences of int
        Widths of the propagation step that ends at level ``l`` (``l = 0`` ends at the input
        points), applied from the coarsest level down.
    """

    def __init__(
        self,
        in_channels: int,
        npoints: Sequence[int],
        radii_m: Sequence[float],
        nsamples: Sequence[int],
        sa_mlps: Sequence[Sequence[int]],
        fp_mlps: Sequence[Sequence[int]],
    ) -> None:
        super().__init__()
        levels = len(npoints)
        if not levels == len(radii_m) == len(nsamples) == len(sa_mlps) == len(fp_mlps):
            raise ValueError("npoints, radii_m, nsamples, sa_mlps and fp_mlps need equal lengths")
        self.sa = nn.ModuleList()
        channels = [in_channels]
        for n, r, k, widths in zip(npoints, radii_m, nsamples, sa_mlps, strict=True):
            sa = SetAbstraction(n, r, k, channels[-1], widths)
            self.sa.append(sa)
            channels.append(sa.out_channels)
        # fp[l] ends at level l (l = 0: the input points); built from the coarsest level down.
        fp: list[FeaturePropagation] = []
        below = channels[-1]
        for lvl in reversed(range(levels)):
            fp.insert(0, FeaturePropagation(below + channels[lvl], fp_mlps[lvl]))
            below = fp[0].out_channels
        self.fp = nn.ModuleList(fp)
        self.out_channels = below

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None) -> torch.Tensor:
        """(B, N, 3), (B, C_in, N) or None -> per-point features (B, C_out, N)."""
        xyzs, feats = [xyz], [features]
        for sa in self.sa:
            centres, out = sa(xyzs[-1], feats[-1])
            xyzs.append(centres)
            feats.append(out)
        current = feats[-1]
        assert current is not None
        for lvl in reversed(range(len(self.sa))):
            current = self.fp[lvl](xyzs[lvl], xyzs[lvl + 1], feats[lvl], current)
        return current
