"""Point-cloud primitives in plain torch: kNN, Chamfer, farthest point sampling, ball query.

All functions take a leading batch shape ``(...)`` shared by their inputs and work
in bounded memory: pairwise distances are formed for chunks of query points so
that at most ``max_pairs`` distances exist at once.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_tensor

__all__ = [
    "KNNResult",
    "knn",
    "nearest_neighbors",
    "chamfer_distance",
    "farthest_point_sampling",
    "ball_query",
    "gather_points",
    "KDTREE_MIN_PAIRS",
]

DEFAULT_MAX_PAIRS = 1 << 22
"""Pairwise distances computed at once by default (16 MB of float32)."""


class KNNResult(NamedTuple):
    """k nearest neighbours of each query point, closest first.

    Attributes:
        distances: ``(..., N, k)`` squared Euclidean distances (differentiable in both
            point sets).
        indices: ``(..., N, k)`` indices into the reference points.
    """

    distances: torch.Tensor
    indices: torch.Tensor


def _pair_check(query: torch.Tensor, reference: torch.Tensor) -> None:
    check_tensor(query, "query", (-1, 3))
    check_tensor(reference, "reference", (-1, 3))
    if query.shape[:-2] != reference.shape[:-2]:
        raise InputError(
            f"query and reference batch shapes differ: {tuple(query.shape)} vs "
            f"{tuple(reference.shape)}"
        )
    if reference.shape[-2] == 0:
        raise InputError("reference point set is empty")


def _chunk_size(num_reference: int, max_pairs: int) -> int:
    return max(1, max_pairs // max(1, num_reference))


def gather_points(points: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Pick points by index along the point axis.

    Args:
        points: ``(..., N, C)``.
        indices: ``(..., *S)`` integer indices into ``N`` (any trailing shape ``S``).

    Returns:
        ``(..., *S, C)``.
    """
    batch = points.shape[:-2]
    flat = indices.reshape(batch + (-1,))
    out = torch.gather(points, -2, flat[..., None].expand(flat.shape + (points.shape[-1],)))
    return out.reshape(indices.shape + (points.shape[-1],))


KDTREE_MIN_PAIRS = 1 << 18
"""On CPU, query/reference sizes with at least this many pairs per cloud search a KD-tree
(exact, ``O((N + M) log M)``) instead of forming the pairwise distances."""


def _brute_force_indices(q: torch.Tensor, r: torch.Tensor, k: int, max_pairs: int) -> torch.Tensor:
    """``(B, N, k)`` indices of the nearest reference points from chunked pairwise distances."""
    n, m = q.shape[1], r.shape[1]
    chunk = _chunk_size(m * q.shape[0], max_pairs)
    r_detached = r.detach()
    r_sq = (r_detached * r_detached).sum(-1)
    indices = []
    for start in range(0, n, chunk):
        qc = q[:, start : start + chunk].detach()
        d2 = (qc * qc).sum(-1)[..., None] + r_sq[:, None, :] - 2 * qc @ r_detached.transpose(1, 2)
        if k == 1:  # argmin is several times faster than topk
            indices.append(d2.argmin(dim=-1, keepdim=True))
        else:
            indices.append(d2.topk(k, dim=-1, largest=False, sorted=True).indices)
    if not indices:
        return torch.zeros((q.shape[0], 0, k), dtype=torch.long, device=q.device)
    return torch.cat(indices, dim=1)


def _kdtree_indices(q: torch.Tensor, r: torch.Tensor, k: int) -> torch.Tensor:
    """``(B, N, k)`` indices of the nearest reference points from one KD-tree per cloud."""
    from scipy.spatial import cKDTree

    queries = q.detach().double().numpy()
    references = r.detach().double().numpy()
    out = np.empty((q.shape[0], q.shape[1], k), dtype=np.int64)

    def search(row: int) -> None:  # scipy releases the GIL: rows run in parallel
        tree = cKDTree(references[row], balanced_tree=False, compact_nodes=False)
        out[row] = tree.query(queries[row], k)[1].reshape(q.shape[1], k)

    threads = min(torch.get_num_threads(), q.shape[0])
    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(search, range(q.shape[0])))
    else:
        for row in range(q.shape[0]):
            search(row)
    return torch.from_numpy(out)


def knn(
    query: torch.Tensor, reference: torch.Tensor, k: int = 1, max_pairs: int = DEFAULT_MAX_PAIRS
) -> KNNResult:
    """The ``k`` nearest reference points of every query point.

    Args:
        query: ``(..., N, 3)``.
        reference: ``(..., M, 3)`` with ``M >= k``.
        k: Neighbours per query point.
        max_pairs: Bound on the number of pairwise distances held at once.

    Returns:
        :class:`KNNResult` with ``(..., N, k)`` squared distances and indices.
    """
    _pair_check(query, reference)
    if k < 1 or k > reference.shape[-2]:
        raise InputError(f"k must be in [1, {reference.shape[-2]}], got {k}")
    batch = query.shape[:-2]
    n, m = query.shape[-2], reference.shape[-2]
    q = query.reshape((-1, n, 3))
    r = reference.reshape((-1, m, 3))
    large = q.device.type == "cpu" and n * m >= KDTREE_MIN_PAIRS
    # non-finite points (a diverged step) keep the brute force's behaviour: no exception
    if large and bool(torch.isfinite(q).all()) and bool(torch.isfinite(r).all()):
        idx = _kdtree_indices(q, r, k)
    else:
        idx = _brute_force_indices(q, r, k, max_pairs)
    neighbours = gather_points(r, idx)  # (B, N, k, 3)
    dist = ((q[:, :, None, :] - neighbours) ** 2).sum(-1)
    # Exact distances may reorder near-ties from the expanded form; keep closest first.
    dist, order = dist.sort(dim=-1)
    idx = torch.gather(idx, -1, order)
    return KNNResult(dist.reshape(batch + (n, k)), idx.reshape(batch + (n, k)))


def nearest_neighbors(
    query: torch.Tensor, reference: torch.Tensor, max_pairs: int = DEFAULT_MAX_PAIRS
) -> KNNResult:
    """Nearest reference point of each query point: :func:`knn` with ``k=1``, squeezed
    to ``(..., N)`` distances and indices."""
    result = knn(query, reference, 1, max_pairs)
    return KNNResult(result.distances[..., 0], result.indices[..., 0])


def chamfer_distance(
    a: torch.Tensor, b: torch.Tensor, max_pairs: int = DEFAULT_MAX_PAIRS
) -> torch.Tensor:
    """Symmetric Chamfer distance: mean squared NN distance a→b plus b→a.

    Args:
        a: ``(..., N, 3)``, ``N >= 1``.
        b: ``(..., M, 3)``, ``M >= 1``.

    Returns:
        ``(...)`` Chamfer distances (squared units), differentiable in ``a`` and ``b``.
    """
    _pair_check(a, b)
    if a.shape[-2] == 0:
        raise InputError("point set a is empty")
    forward = nearest_neighbors(a, b, max_pairs).distances.mean(-1)
    backward = nearest_neighbors(b, a, max_pairs).distances.mean(-1)
    return forward + backward


def farthest_point_sampling(
    points: torch.Tensor,
    n: int,
    random_start: bool = False,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Greedy farthest point sampling.

    Starting from point 0 (or a random point drawn from ``generator``), repeatedly
    adds the point farthest from those chosen so far; ties go to the lowest index.

    Args:
        points: ``(..., N, 3)``.
        n: Points to pick, ``1 <= n <= N``.
        random_start: Start from a random point instead of index 0.
        generator: Random source for the start (deterministic when seeded).

    Returns:
        ``(..., n)`` indices into ``N``, in the order picked.
    """
    check_tensor(points, "points", (-1, 3))
    total = points.shape[-2]
    if n < 1 or n > total:
        raise InputError(f"n must be in [1, {total}], got {n}")
    batch = points.shape[:-2]
    p = points.detach().reshape((-1, total, 3))
    b = p.shape[0]
    chosen = torch.zeros((b, n), dtype=torch.long)
    if random_start:
        chosen[:, 0] = torch.randint(total, (b,), generator=generator)
    rows = torch.arange(b)
    nearest = torch.full((b, total), float("inf"), dtype=p.dtype)
    for i in range(1, n):
        last = p[rows, chosen[:, i - 1]]  # (B, 3)
        nearest = torch.minimum(nearest, ((p - last[:, None, :]) ** 2).sum(-1))
        chosen[:, i] = nearest.argmax(dim=-1)
    return chosen.reshape(batch + (n,))


def ball_query(
    centers: torch.Tensor,
    points: torch.Tensor,
    radius: float,
    k: int,
    max_pairs: int = DEFAULT_MAX_PAIRS,
) -> torch.Tensor:
    """Up to ``k`` points within ``radius`` of each centre (PointNet++ grouping).

    The first ``k`` points by index inside the ball are taken; when fewer are
    inside, the first one found is repeated; when none is (a centre away from the
    cloud), the nearest point fills the group.

    Args:
        centers: ``(..., S, 3)``.
        points: ``(..., N, 3)``.
        radius: Ball radius (> 0).
        k: Group size (>= 1).

    Returns:
        ``(..., S, k)`` indices into ``N``.
    """
    _pair_check(centers, points)
    if not radius > 0:
        raise InputError(f"radius must be positive, got {radius}")
    if k < 1:
        raise InputError(f"k must be at least 1, got {k}")
    batch = centers.shape[:-2]
    s, total = centers.shape[-2], points.shape[-2]
    c = centers.detach().reshape((-1, s, 3))
    p = points.detach().reshape((-1, total, 3))
    chunk = _chunk_size(total * c.shape[0], max_pairs)
    arange = torch.arange(total)
    p_sq = (p * p).sum(-1)[:, None, :]
    groups = []
    for start in range(0, s, chunk):
        cc = c[:, start : start + chunk]
        d2 = (cc * cc).sum(-1)[..., None] + p_sq - 2 * cc @ p.transpose(1, 2)
        inside = d2 < radius * radius
        candidate = torch.where(inside, arange, total)
        take = min(k, total)
        first = candidate.topk(take, dim=-1, largest=False, sorted=True).values
        if take < k:
            first = torch.cat((first, first.new_full(first.shape[:-1] + (k - take,), total)), -1)
        head = first[..., :1]
        head = torch.where(head == total, d2.argmin(dim=-1, keepdim=True), head)
        groups.append(torch.where(first == total, head, first))
    return torch.cat(groups, dim=1).reshape(batch + (s, k))
