"""PointNet++ point operations in plain PyTorch, batched and vectorized (CPU and CUDA).

Every function works on a batch of clouds of equal size and is made of tensor operations over the
whole batch: no Python loop runs over points. :func:`farthest_point_sample` loops over its
``n_samples`` iterations, which is inherent to the greedy algorithm (each pick depends on the
previous one); each iteration is a handful of tensor operations over all ``B x N`` points.

Squared distances are always formed as ``dx * dx + dy * dy + dz * dz`` in the input's dtype, so
that a reference written the same way (:mod:`pipeline.detectors.pointrcnn.naive_ops`) gives
bit-identical distances and hence identical indices.

Shapes: ``B`` clouds, ``N`` points each, ``M`` centres / queries, ``K`` neighbours, ``C``
feature channels. Coordinates are ``(..., 3)`` metres; features are channel-first ``(B, C, N)``
as 1x1 convolutions expect.
"""

from __future__ import annotations

import torch

__all__ = [
    "ball_query",
    "farthest_point_sample",
    "first_k_true",
    "gather_points",
    "group_points",
    "squared_distances",
    "three_interpolate",
    "three_nn",
]

#: Largest number of elements of one pairwise-distance block (bounds memory: 2**24 floats = 64 MiB).
BLOCK_ELEMENTS = 1 << 24


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Pairwise squared distances of ``a`` (B, M, 3) to ``b`` (B, N, 3): shape (B, M, N)."""
    d0 = a[:, :, None, 0] - b[:, None, :, 0]
    d1 = a[:, :, None, 1] - b[:, None, :, 1]
    d2 = a[:, :, None, 2] - b[:, None, :, 2]
    return d0 * d0 + d1 * d1 + d2 * d2


def _row_block(batch: int, rows: int, cols: int) -> int:
    """Rows per block so that a (batch, block, cols) tensor stays under :data:`BLOCK_ELEMENTS`."""
    return max(1, min(rows, BLOCK_ELEMENTS // max(1, batch * cols)))


def farthest_point_sample(xyz: torch.Tensor, n_samples: int) -> torch.Tensor:
    """Greedy farthest point sampling.

    The first pick is point 0; each next pick is the point whose squared distance to the picks
    so far is largest (the lowest index among exact ties, as ``torch.argmax`` returns).

    Parameters
    ----------
    xyz : Tensor of shape (B, N, 3)
        The clouds.
    n_samples : int
        Points to pick, 1 <= n_samples <= N.

    Returns
    -------
    Tensor of shape (B, n_samples), int64
        Indices into ``N``, in the order picked.
    """
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    batch, n_points, _ = xyz.shape
    if not 1 <= n_samples <= n_points:
        raise ValueError(f"n_samples must be in 1..{n_points}, got {n_samples}")
    picks = torch.zeros(batch, n_samples, dtype=torch.long, device=xyz.device)
    nearest = torch.full((batch, n_points), float("inf"), dtype=xyz.dtype, device=xyz.device)
    rows = torch.arange(batch, device=xyz.device)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    last = torch.zeros(batch, dtype=torch.long, device=xyz.device)
    for i in range(1, n_samples):
        centre = xyz[rows, last]  # (B, 3)
        d0 = x - centre[:, 0:1]
        d1 = y - centre[:, 1:2]
        d2 = z - centre[:, 2:3]
        torch.minimum(nearest, d0 * d0 + d1 * d1 + d2 * d2, out=nearest)
        last = torch.argmax(nearest, dim=1)
        picks[:, i] = last
    return picks


def first_k_true(mask: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The first ``k`` positions (lowest indices) where ``mask`` is true, along its last axis.

    Parameters
    ----------
    mask : Tensor of shape (..., N), bool
    k : int
        Positions wanted, >= 1.

    Returns
    -------
    idx : Tensor of shape (..., k), int64
        The true positions in increasing order; when a row has fewer than ``k``, the remaining
        slots repeat its found positions cyclically (slot ``j`` holds found position
        ``j mod count``); a row with none holds 0 everywhere.
    count : Tensor of shape (...), int64
        How many of the ``k`` slots hold distinct true positions (``min(k, mask.sum(-1))``).
    """
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    n = mask.shape[-1]
    positions = torch.arange(n, device=mask.device)
    key = torch.where(mask, positions, torch.full_like(positions, n))
    kk = min(k, n)
    found = torch.topk(key, kk, dim=-1, largest=False, sorted=True).values
    count = mask.sum(dim=-1).clamp(max=kk)
    slots = torch.arange(k, device=mask.device)
    cyclic = slots % count.clamp(min=1).unsqueeze(-1)  # (..., k)
    idx = torch.gather(found, -1, cyclic)
    idx = torch.where(count.unsqueeze(-1) > 0, idx, torch.zeros_like(idx))
    return idx, count


def ball_query(
    xyz: torch.Tensor, centres: torch.Tensor, radius_m: float, n_neighbours: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Up to ``n_neighbours`` points within ``radius_m`` of each centre (lowest indices first).

    A point is within the ball when its squared distance is ``<= radius_m ** 2``.

    Parameters
    ----------
    xyz : Tensor of shape (B, N, 3)
        The clouds.
    centres : Tensor of shape (B, M, 3)
        Ball centres.
    radius_m : float
        Ball radius, metres, > 0.
    n_neighbours : int
        Neighbours per ball, >= 1.

    Returns
    -------
    idx : Tensor of shape (B, M, n_neighbours), int64
        See :func:`first_k_true` (short balls repeat their points; empty balls hold 0).
    count : Tensor of shape (B, M), int64
        Distinct neighbours found, at most ``n_neighbours``.
    """
    if xyz.ndim != 3 or centres.ndim != 3 or xyz.shape[0] != centres.shape[0]:
        raise ValueError(
            f"xyz (B, N, 3) and centres (B, M, 3) needed, got {tuple(xyz.shape)}, "
            f"{tuple(centres.shape)}"
        )
    if not radius_m > 0:
        raise ValueError(f"radius_m must be > 0, got {radius_m}")
    batch, n_centres, _ = centres.shape
    r2 = float(radius_m) ** 2
    step = _row_block(batch, n_centres, xyz.shape[1])
    idx_parts, count_parts = [], []
    for start in range(0, n_centres, step):
        d2 = squared_distances(centres[:, start : start + step], xyz)
        idx, count = first_k_true(d2 <= r2, n_neighbours)
        idx_parts.append(idx)
        count_parts.append(count)
    return torch.cat(idx_parts, dim=1), torch.cat(count_parts, dim=1)


def gather_points(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Columns ``idx`` (B, M) of ``features`` (B, C, N): shape (B, C, M)."""
    channels = features.shape[1]
    return torch.gather(features, 2, idx.unsqueeze(1).expand(-1, channels, -1))


def group_points(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Neighbourhoods ``idx`` (B, M, K) of ``features`` (B, C, N): shape (B, C, M, K)."""
    batch, n_centres, k = idx.shape
    flat = gather_points(features, idx.reshape(batch, n_centres * k))
    return flat.reshape(batch, features.shape[1], n_centres, k)


def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The three nearest ``known`` points of every ``unknown`` point.

    Parameters
    ----------
    unknown : Tensor of shape (B, N, 3)
    known : Tensor of shape (B, M, 3), M >= 3

    Returns
    -------
    d2 : Tensor of shape (B, N, 3)
        Squared distances, increasing.
    idx : Tensor of shape (B, N, 3), int64
        Indices into ``M``.
    """
    if known.shape[1] < 3:
        raise ValueError(f"three_nn needs at least 3 known points, got {known.shape[1]}")
    batch, n_unknown, _ = unknown.shape
    step = _row_block(batch, n_unknown, known.shape[1])
    d_parts, i_parts = [], []
    for start in range(0, n_unknown, step):
        d2 = squared_distances(unknown[:, start : start + step], known)
        best = torch.topk(d2, 3, dim=-1, largest=False, sorted=True)
        d_parts.append(best.values)
        i_parts.append(best.indices)
    return torch.cat(d_parts, dim=1), torch.cat(i_parts, dim=1)


def three_interpolate(
    features: torch.Tensor, idx: torch.Tensor, weights: torch.Tensor
) -> torch.Tensor:
    """Weighted sum of three known points' features.

    Parameters
    ----------
    features : Tensor of shape (B, C, M)
        Features of the known points.
    idx : Tensor of shape (B, N, 3), int64
        From :func:`three_nn`.
    weights : Tensor of shape (B, N, 3)
        Per-neighbour weights (usually inverse distances normalised to sum 1).

    Returns
    -------
    Tensor of shape (B, C, N)
    """
    grouped = group_points(features, idx)  # (B, C, N, 3)
    return (grouped * weights.unsqueeze(1)).sum(dim=-1)
