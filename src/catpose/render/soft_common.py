"""Pieces shared by the soft rasterizer and the point renderer (pure torch).

Both renderers work on (pixel, primitive) pairs: every primitive (a projected
triangle or splat) touches only the pixels of its screen-space bounding box grown
by the distance at which its soft coverage becomes negligible, so the pairs are
enumerated from those boxes instead of forming a dense pixels x primitives grid.
Per pixel, the soft coverages ``D_j`` combine as ``1 - prod_j (1 - D_j)`` and the
depths as a softmax over ``log D_j + (far - z_j) / ((far - near) * gamma)``
(SoftRas), normalised over the primitives only: the result is the mean depth of
what covers the pixel, with its coverage kept separately.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from catpose.errors import InputError
from catpose.geometry.camera import Intrinsics
from catpose.render.base import Window

__all__ = ["PixelPairs", "enumerate_pixel_pairs", "soft_aggregate", "project_to_window"]

DEFAULT_MAX_PAIRS = 4_000_000


class PixelPairs(NamedTuple):
    """(pixel, primitive) pairs.

    Attributes:
        primitive: ``(P,)`` primitive index of each pair.
        pixel: ``(P,)`` flat pixel index ``v * width + u`` inside the window.
        u, v: ``(P,)`` float pixel-centre coordinates inside the window.
    """

    primitive: torch.Tensor
    pixel: torch.Tensor
    u: torch.Tensor
    v: torch.Tensor


def project_to_window(points: torch.Tensor, intrinsics: Intrinsics, window: Window) -> torch.Tensor:
    """``(N, 3)`` camera-frame points -> ``(N, 2)`` pixel coordinates inside ``window``.

    Points must have ``z > 0`` (callers cull the others first).
    """
    z = points[:, 2]
    u = intrinsics.fx * points[:, 0] / z + intrinsics.cx - window.x0
    v = intrinsics.fy * points[:, 1] / z + intrinsics.cy - window.y0
    return torch.stack((u, v), dim=-1)


def enumerate_pixel_pairs(
    lo: torch.Tensor, hi: torch.Tensor, window: Window, max_pairs: int = DEFAULT_MAX_PAIRS
) -> PixelPairs:
    """Every (pixel centre, primitive) pair with the centre inside the primitive's box.

    Args:
        lo: ``(K, 2)`` lower corners ``(u, v)`` of the (grown) boxes, window pixels.
        hi: ``(K, 2)`` upper corners.
        window: The rendered window (pixel centres at integer coordinates).
        max_pairs: Raise instead of allocating more pairs than this (memory bound).

    Returns:
        :class:`PixelPairs`, primitive-major.
    """
    with torch.no_grad():
        u0 = torch.ceil(lo[:, 0]).clamp(min=0).long()
        v0 = torch.ceil(lo[:, 1]).clamp(min=0).long()
        u1 = torch.floor(hi[:, 0]).clamp(max=window.width - 1).long()
        v1 = torch.floor(hi[:, 1]).clamp(max=window.height - 1).long()
        width = (u1 - u0 + 1).clamp(min=0)
        height = (v1 - v0 + 1).clamp(min=0)
        counts = width * height
        total = int(counts.sum())
        if total > max_pairs:
            raise InputError(
                f"the soft renderer would need {total} pixel/primitive pairs (limit {max_pairs}); "
                f"lower sigma, render a smaller window, or raise max_pairs"
            )
        primitive = torch.repeat_interleave(torch.arange(lo.shape[0]), counts)
        start = torch.cumsum(counts, 0) - counts
        local = torch.arange(total) - start[primitive]
        w = width[primitive]
        u = u0[primitive] + local % w.clamp(min=1)
        v = v0[primitive] + local // w.clamp(min=1)
        pixel = v * window.width + u
    return PixelPairs(primitive, pixel, u.to(lo.dtype), v.to(lo.dtype))


def soft_aggregate(
    pixel: torch.Tensor,
    logit: torch.Tensor,
    depth: torch.Tensor,
    counts_towards_mask: torch.Tensor,
    num_pixels: int,
    gamma: float,
    near: float,
    far: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Combine per-pair soft coverage and depth into per-pixel images.

    Args:
        pixel: ``(P,)`` flat pixel index of each pair.
        logit: ``(P,)`` coverage logits ``s``: the soft coverage is ``D = sigmoid(s)``
            (log-space throughout, so far-outside pairs cannot win the depth softmax).
        depth: ``(P,)`` z of the primitive at the pixel.
        counts_towards_mask: ``(P,)`` bool, False for static geometry.
        num_pixels: Pixels in the window.
        gamma: Depth softmax temperature (relative to ``far - near``); -> 0 is a z-buffer.
        near, far: Depth range for normalising z.

    Returns:
        ``(depth, mask, coverage)`` flat ``(num_pixels,)`` images: mean depth of what
        covers the pixel, coverage by the dynamic primitives, coverage by all.
    """
    dtype = logit.dtype
    log_cover = torch.nn.functional.logsigmoid(logit)
    log_miss = torch.nn.functional.logsigmoid(-logit)
    total_log_miss = torch.zeros(num_pixels, dtype=dtype).index_add(0, pixel, log_miss)
    mask_log_miss = torch.zeros(num_pixels, dtype=dtype).index_add(
        0, pixel, torch.where(counts_towards_mask, log_miss, torch.zeros_like(log_miss))
    )
    score = log_cover + (far - depth) / ((far - near) * gamma)
    peak = torch.full((num_pixels,), -torch.inf, dtype=dtype).scatter_reduce(
        0, pixel, score.detach(), reduce="amax", include_self=True
    )
    weight = torch.exp(score - peak[pixel])
    norm = torch.zeros(num_pixels, dtype=dtype).index_add(0, pixel, weight)
    weighted = torch.zeros(num_pixels, dtype=dtype).index_add(0, pixel, weight * depth)
    touched = norm > 0
    mean_depth = torch.where(touched, weighted / norm.clamp(min=1e-30), torch.zeros_like(norm))
    covered = -torch.expm1(total_log_miss)
    mask = -torch.expm1(mask_log_miss)
    mean_depth = torch.where(covered > 1e-6, mean_depth, torch.zeros_like(mean_depth))
    return mean_depth, mask, covered
