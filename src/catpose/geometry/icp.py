"""Iterative closest point alignment (point-to-point, trimmed, optional scale)."""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.pointcloud import nearest_neighbors
from catpose.geometry.similarity import Similarity
from catpose.geometry.umeyama import umeyama

__all__ = ["DEFAULT_MAX_ITERATIONS", "ICPResult", "icp", "icp_detailed"]

DEFAULT_MAX_ITERATIONS = 300
"""Iteration cap: a safety net, not the stopping rule. Scaled ICP of a template to a
partial view converges slowly (on the demo's 78 test crops it needs a median 79 and at
most 289 iterations to meet the 1e-6 tolerance; the former cap of 50 stopped most runs
several degrees short)."""

Direction = Literal["dst_to_src", "src_to_dst", "symmetric"]


class ICPResult(NamedTuple):
    """Outcome of :func:`icp_detailed`.

    Attributes:
        similarity: Transform mapping ``src`` onto ``dst`` (batch shape ``()``).
        rmse: Root mean squared distance of the kept correspondences at the end.
        iterations: Iterations run.
        converged: Whether a stopping tolerance was met before ``max_iterations``.
    """

    similarity: Similarity
    rmse: float
    iterations: int
    converged: bool


def _correspondences(
    moved: torch.Tensor, src: torch.Tensor, dst: torch.Tensor, direction: Direction
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Matched ``(source points, target points, squared distances)``."""
    parts_src, parts_dst, parts_d = [], [], []
    if direction in ("dst_to_src", "symmetric"):
        nn = nearest_neighbors(dst, moved)
        parts_src.append(src[nn.indices])
        parts_dst.append(dst)
        parts_d.append(nn.distances)
    if direction in ("src_to_dst", "symmetric"):
        nn = nearest_neighbors(moved, dst)
        parts_src.append(src)
        parts_dst.append(dst[nn.indices])
        parts_d.append(nn.distances)
    return torch.cat(parts_src), torch.cat(parts_dst), torch.cat(parts_d)


def _step_size(before: Similarity, after: Similarity, extent: float) -> float:
    """Largest change of the 3x4 ``[sR | t]`` block, translation relative to ``extent``."""
    delta = after.matrix()[:3] - before.matrix()[:3]
    delta[:, 3] /= extent
    return float(delta.abs().max())


def icp_detailed(
    src: torch.Tensor,
    dst: torch.Tensor,
    init: Similarity | None = None,
    estimate_scale: bool = False,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    tolerance: float = 1e-6,
    direction: Direction = "dst_to_src",
    overlap: float = 0.9,
    max_distance: float | None = None,
    axis: torch.Tensor | None = None,
) -> ICPResult:
    """Align ``src`` onto ``dst`` by point-to-point ICP; see :func:`icp`."""
    check_tensor(src, "src", (3,))
    check_tensor(dst, "dst", (3,))
    if src.dim() != 2 or dst.dim() != 2:
        raise InputError(
            f"src and dst must be (N, 3) and (M, 3), got {tuple(src.shape)}, {tuple(dst.shape)}"
        )
    if src.shape[0] < 3 or dst.shape[0] < 3:
        raise InputError(
            f"icp needs at least 3 points in src and dst, got {src.shape[0]} and {dst.shape[0]}"
        )
    check_finite(src, "src")
    check_finite(dst, "dst")
    if direction not in ("dst_to_src", "src_to_dst", "symmetric"):
        raise InputError(
            f"direction must be dst_to_src, src_to_dst or symmetric, got {direction!r}"
        )
    if not 0 < overlap <= 1:
        raise InputError(f"overlap must be in (0, 1], got {overlap}")
    if max_iterations < 1:
        raise InputError(f"max_iterations must be at least 1, got {max_iterations}")
    dtype = torch.float64
    src64, dst64 = src.detach().to(dtype), dst.detach().to(dtype)
    current = Similarity.identity((), dtype) if init is None else init.detach().to(dtype)
    if current.batch_shape != ():
        raise InputError("icp init must be a single (unbatched) Similarity")

    extent = float((dst64.amax(0) - dst64.amin(0)).norm()) or 1.0
    previous = float("inf")
    error = float("inf")
    converged = False
    iterations = 0
    with torch.no_grad():
        for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported below
            moved = current.apply(src64)
            pair_src, pair_dst, dist = _correspondences(moved, src64, dst64, direction)
            keep = torch.ones_like(dist, dtype=torch.bool)
            if overlap < 1:
                count = max(3, int(round(overlap * dist.shape[0])))
                keep = torch.zeros_like(keep)
                keep[dist.topk(count, largest=False).indices] = True
            if max_distance is not None:
                keep = keep & (dist <= max_distance * max_distance)
            if int(keep.sum()) < 3:
                raise InputError(
                    "icp: fewer than 3 correspondences within max_distance; the clouds do "
                    "not overlap under the initial transform"
                )
            error = float(dist[keep].mean())
            if previous < float("inf") and abs(previous - error) <= tolerance * max(
                previous, 1e-30
            ):
                converged = True
                break
            previous = error
            updated = umeyama(
                pair_src[keep],
                pair_dst[keep],
                estimate_scale=estimate_scale,
                check_degenerate=False,
                axis=axis,
            )
            step = _step_size(current, updated, extent)
            current = updated
            if step <= tolerance:
                converged = True
                break
    result = current.to(src.dtype)
    return ICPResult(result, error**0.5, iterations, converged)


def icp(
    src: torch.Tensor,
    dst: torch.Tensor,
    init: Similarity | None = None,
    estimate_scale: bool = False,
    max_iterations: int = DEFAULT_MAX_ITERATIONS,
    tolerance: float = 1e-6,
    direction: Direction = "dst_to_src",
    overlap: float = 0.9,
    max_distance: float | None = None,
    axis: torch.Tensor | None = None,
) -> Similarity:
    """Align ``src`` onto ``dst`` with point-to-point ICP.

    Each iteration matches points to their nearest neighbours under the current
    transform, keeps the closest ``overlap`` fraction of the pairs (trimmed ICP)
    and any within ``max_distance``, and refits the transform by (weighted)
    Umeyama. It stops when the mean squared distance of the kept pairs changes by
    less than ``tolerance`` (relative), when an update changes no entry of
    ``[sR | t / extent(dst)]`` by more than ``tolerance``, or after ``max_iterations``.

    The default ``direction="dst_to_src"`` matches every ``dst`` point to the
    transformed ``src``: right when ``dst`` is a partial view of the complete model
    ``src`` (an observed depth cloud against a template).

    Args:
        src: ``(N, 3)`` points to move (e.g. the model).
        dst: ``(M, 3)`` points to align to (e.g. the observation).
        init: Initial transform (default identity).
        estimate_scale: Also fit a uniform scale.
        max_iterations: Iteration cap (a safety net; the tolerance ends a run).
        tolerance: Relative change of the error that counts as converged.
        direction: ``"dst_to_src"``, ``"src_to_dst"`` or ``"symmetric"`` matching.
        overlap: Fraction of pairs kept per iteration, in ``(0, 1]``.
        max_distance: Optional hard rejection distance (same units as the points).
        axis: ``(3,)`` direction: every refit rotation is about it (see
            :func:`~catpose.geometry.umeyama.umeyama`), so ``T``'s rotation is too when
            ``init``'s is (e.g. identity).

    Returns:
        The :class:`Similarity` ``T`` with ``T.apply(src) ≈ dst`` (not differentiable).
    """
    return icp_detailed(
        src, dst, init, estimate_scale, max_iterations, tolerance, direction, overlap,
        max_distance, axis,
    ).similarity  # fmt: skip
