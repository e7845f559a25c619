"""PointNet++ point operations in plain PyTorch, batched and vectorized (CPU and CUDA).

Every function works on a batch of clouds of equal size and is made of tensor operations over the
whole batch: no Python loop runs over points. :func:`farthest_point_sample` loops over its
``n_samples`` iterations, which is inherent to the greedy algorithm (each pick depends on the
previous one); each iteration is a handful of tensor operations over all ``B x N`` points.
:func:`ball_query` and :func:`three_nn` search only the points near each query (a sort by
(cloud, x column, y) and binary searches, :func:`_radius_search`); their Python loops run over a
few blocks of queries and radius doublings.

Squared distances are always formed as ``dx * dx + dy * dy + dz * dz`` in the input's dtype, so
that a reference written the same way (:mod:`pipeline.detectors.pointrcnn.naive_ops`) gives
bit-identical distances and hence identical indices.

Shapes: ``B`` clouds, ``N`` points each, ``M`` centres / queries, ``K`` neighbours, ``C``
feature channels. Coordinates are ``(..., 3)`` metres; features are channel-first ``(B, C, N)``
as 1x1 convolutions expect.
"""

from __future__ import annotations

import numpy as np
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
#: Largest padded candidate block of :func:`ball_query` (centres x longest x-window).
QUERY_BLOCK_ELEMENTS = 1 << 20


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
    flat = xyz.reshape(batch * n_points, 3)
    offsets = torch.arange(batch, device=xyz.device) * n_points
    coords = xyz.permute(2, 0, 1).contiguous()  # (3, B, N): contiguous rows per coordinate
    picks = [torch.zeros(batch, dtype=torch.long, device=xyz.device)]
    nearest = torch.full((batch, n_points), float("inf"), dtype=xyz.dtype, device=xyz.device)
    diff = torch.empty_like(coords)
    d2 = torch.empty_like(nearest)
    for _ in range(1, n_samples):
        centre = flat.index_select(0, picks[-1] + offsets)  # (B, 3)
        torch.sub(coords, centre.t().unsqueeze(-1), out=diff)
        diff.mul_(diff)
        torch.sum(diff, dim=0, out=d2)  # (dx * dx + dy * dy) + dz * dz, as the reference
        torch.minimum(nearest, d2, out=nearest)
        picks.append(torch.argmax(nearest, dim=1))
    return torch.stack(picks, dim=1)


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

    The points are bucketed once into columns of width ``radius_m`` along x and sorted by
    (column, y); the points of one column whose y lies within ``radius_m`` of a centre's are then
    one contiguous run (two binary searches). Each centre looks only at the runs of the (at most
    four) columns its ball can touch, instead of at all ``N`` points; runs are processed in blocks
    of similar length, each padded to its longest run, and the first ``n_neighbours`` indices of
    the runs are merged.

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
    if n_neighbours < 1:
        raise ValueError(f"n_neighbours must be >= 1, got {n_neighbours}")
    batch, n_points, _ = xyz.shape
    n_centres = centres.shape[1]
    device = xyz.device
    query_batch = torch.arange(batch, device=device).repeat_interleave(n_centres)
    found = _radius_search(
        xyz, centres.reshape(-1, 3), query_batch, float(radius_m), n_neighbours, by_distance=False
    )
    count = (found < n_points).sum(dim=-1)
    cyclic = torch.arange(n_neighbours, device=device) % count.clamp(min=1)[:, None]
    chosen = torch.gather(found, 1, cyclic)
    idx = torch.where(count[:, None] > 0, chosen, torch.zeros_like(chosen))
    return idx.reshape(batch, n_centres, n_neighbours), count.reshape(batch, n_centres)


#: Sentinel key of "no point" in :func:`_radius_search` by distance.
_NO_KEY = torch.iinfo(torch.int64).max


def _radius_search(
    xyz: torch.Tensor,
    queries: torch.Tensor,
    query_batch: torch.Tensor,
    radius_m: float,
    k: int,
    *,
    by_distance: bool,
) -> torch.Tensor:
    """The ``k`` smallest keys of the points within ``radius_m`` of each query.

    ``xyz`` (B, N, 3); ``queries`` (Q, 3) with their cloud ``query_batch`` (Q,). A point's key is
    its index in its cloud (``by_distance=False``; "none" is ``N``), or ``(bits of its float32
    squared distance) << 32 | index`` (``by_distance=True``: ordered by distance, then index;
    "none" is :data:`_NO_KEY`). Returns (Q, k) int64 keys in increasing order.

    Points are bucketed into columns of width ``radius_m`` along x and sorted by (cloud, column,
    y); a column's points whose y lies within ``radius_m`` of a query's are then one contiguous
    run (two binary searches). Each query looks only at the runs of the (at most four) columns
    its ball can touch; runs are processed in blocks of similar length, each padded to its
    longest run, and their ``k`` smallest keys are merged.
    """
    batch, n_points, _ = xyz.shape
    device = xyz.device
    n_queries = queries.shape[0]
    none = _NO_KEY if by_distance else n_points
    r = radius_m
    r2 = r * r
    margin = r * (1 + 1e-5) + 1e-6  # a superset of the ball's x and y ranges
    x64, y64 = xyz[..., 0].double(), xyz[..., 1].double()
    x0 = x64.amin(dim=1) - 2 * margin  # (B,)
    y0 = y64.amin(dim=1) - 2 * margin
    stride = float((y64 - y0[:, None]).amax()) + 4 * margin + 1.0  # > any y offset reachable
    column = torch.floor((x64 - x0[:, None]) / r)
    cloud_span = (float(column.amax()) + 8.0) * stride  # > any column key of one cloud
    cloud = torch.arange(batch, device=device, dtype=torch.float64)[:, None] * cloud_span
    sorted_key, order = torch.sort((cloud + column * stride + (y64 - y0[:, None])).reshape(-1),
                                   stable=True)  # fmt: skip
    qb = query_batch
    cx, cy = queries[:, 0].double() - x0[qb], queries[:, 1].double() - y0[qb]
    c_lo = torch.floor((cx - margin) / r)
    c_hi = torch.floor((cx + margin) / r)
    cols = c_lo[:, None] + torch.arange(4, device=device, dtype=torch.float64)  # (Q, 4)
    base = qb.double()[:, None] * cloud_span + cols * stride + cy[:, None]
    lo = torch.searchsorted(sorted_key, (base - margin).reshape(-1))
    hi = torch.searchsorted(sorted_key, (base + margin).reshape(-1), right=True)
    width = torch.where((cols <= c_hi[:, None]).reshape(-1), hi - lo, 0)
    flat_xyz = xyz.reshape(batch * n_points, 3)
    row_query = torch.arange(n_queries, device=device).repeat_interleave(4)
    row_base = qb[row_query] * n_points  # first flat index of the row's cloud
    firsts = torch.full((len(width), k), none, dtype=torch.long, device=device)
    by_width = torch.argsort(width)
    widths = width[by_width].cpu().numpy()
    start = int(np.searchsorted(widths, 0, side="right"))  # empty runs stay "none"
    while start < len(widths):  # over blocks of runs (a few), never over points
        # Largest block [start, stop) whose padded size (runs * longest run) fits the budget.
        cost = np.arange(1, len(widths) - start + 1) * widths[start:]
        stop = start + max(1, int(np.searchsorted(cost, QUERY_BLOCK_ELEMENTS, side="right")))
        sel = by_width[start:stop]
        span = int(widths[stop - 1])
        slots = torch.arange(span, device=device)
        pos = (lo[sel, None] + slots).clamp(max=batch * n_points - 1)  # in sorted order
        cand = order[pos]  # flat point indices
        d = flat_xyz[cand] - queries[row_query[sel], None, :]
        d2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]
        inside = (slots < width[sel, None]) & (d2 <= r2)
        local = cand - row_base[sel, None]  # index within the cloud
        if by_distance:
            bits = d2.to(torch.float32).view(torch.int32).to(torch.int64)  # d2 >= 0: monotone
            key = torch.where(inside, (bits << 32) | local, _NO_KEY)
        else:
            key = torch.where(inside, local, n_points)
        kk = min(k, span)
        firsts[sel, :kk] = torch.topk(key, kk, dim=-1, largest=False, sorted=True).values
        start = stop
    merged = firsts.reshape(n_queries, 4 * k)
    return torch.topk(merged, k, dim=-1, largest=False, sorted=True).values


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
    """The three nearest ``known`` points of every ``unknown`` point (ties: lowest index).

    For float32 clouds, a radius search (:func:`_radius_search`) with a radius that starts at
    about twice the mean spacing of the known points and doubles for the queries that found
    fewer than three; any other dtype compares all pairs.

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
    if unknown.dtype != torch.float32 or known.dtype != torch.float32:
        return _three_nn_all_pairs(unknown, known)
    batch, n_unknown, _ = unknown.shape
    device = unknown.device
    lo = torch.minimum(unknown.amin(dim=1), known.amin(dim=1)).double()  # (B, 3)
    hi = torch.maximum(unknown.amax(dim=1), known.amax(dim=1)).double()
    diagonal = float((hi - lo).norm(dim=1).amax())
    extent = (hi - lo)[:, :2].clamp(min=1e-3)
    radius = max(1e-3, 2.0 * float((extent[:, 0] * extent[:, 1] / known.shape[1]).amax().sqrt()))
    queries = unknown.reshape(-1, 3)
    query_batch = torch.arange(batch, device=device).repeat_interleave(n_unknown)
    keys = torch.full((batch * n_unknown, 3), _NO_KEY, dtype=torch.long, device=device)
    todo = torch.arange(batch * n_unknown, device=device)
    while todo.numel():  # over radius doublings (a few), never over points
        got = _radius_search(known, queries[todo], query_batch[todo], radius, 3, by_distance=True)
        done = got[:, 2] != _NO_KEY
        keys[todo[done]] = got[done]
        todo = todo[~done]
        if radius > 2 * diagonal + 1.0:  # every known point was within reach
            raise AssertionError("three_nn: radius search failed to find three points")
        radius *= 2
    idx = keys & 0xFFFFFFFF
    d2 = (keys >> 32).to(torch.int32).view(torch.float32)
    return d2.reshape(batch, n_unknown, 3), idx.reshape(batch, n_unknown, 3)


def _three_nn_all_pairs(
    unknown: torch.Tensor, known: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`three_nn` over all pairs (blocks of queries; a stable sort orders ties by index)."""
    batch, n_unknown, _ = unknown.shape
    step = _row_block(batch, n_unknown, known.shape[1])
    d_parts, i_parts = [], []
    for start in range(0, n_unknown, step):
        d2 = squared_distances(unknown[:, start : start + step], known)
        values, indices = torch.sort(d2, dim=-1, stable=True)
        d_parts.append(values[..., :3])
        i_parts.append(indices[..., :3])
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
