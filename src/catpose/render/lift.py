"""Lift rendered depth back to camera-frame points."""

from __future__ import annotations

from typing import NamedTuple

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_tensor
from catpose.geometry.camera import Intrinsics
from catpose.render.base import Window

__all__ = ["LiftedPoints", "lift", "lift_weighted"]


class LiftedPoints(NamedTuple):
    """Points lifted from a render.

    Attributes:
        points: ``(M, 3)`` camera-frame points, row-major pixel order.
        weights: ``(M,)`` the pixels' coverage (differentiable: it carries the
            silhouette motion, which the positions of interior points do not).
        pixels: ``(M, 2)`` integer ``(u, v)`` of each point in the full image.
    """

    points: torch.Tensor
    weights: torch.Tensor
    pixels: torch.Tensor


def lift_weighted(
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: Intrinsics,
    min_coverage: float = 0.5,
    window: Window | None = None,
) -> LiftedPoints:
    """Back-project the pixels whose coverage is at least ``min_coverage``.

    Args:
        depth: ``(H, W)`` rendered z-depth (:attr:`RenderOutput.depth`: already divided
            by the coverage, so edge pixels hold the mean depth of what covers them).
        mask: ``(H, W)`` coverage in ``[0, 1]``.
        intrinsics: The full camera.
        min_coverage: Coverage threshold in ``(0, 1]``; low-coverage edge pixels mix
            surfaces and are dropped.
        window: The part of the camera image ``depth`` covers (default: all of it).

    Returns:
        :class:`LiftedPoints`; differentiable in ``depth`` and ``mask``, finite.
    """
    check_tensor(depth, "depth")
    check_tensor(mask, "mask")
    if depth.dim() != 2 or depth.shape != mask.shape:
        raise InputError(
            f"depth and mask must be equal (H, W) images, got {tuple(depth.shape)} "
            f"and {tuple(mask.shape)}"
        )
    if not 0 < min_coverage <= 1:
        raise InputError(f"min_coverage must be in (0, 1], got {min_coverage}")
    window = window or Window.full(intrinsics)
    if (window.height, window.width) != tuple(depth.shape):
        raise InputError(
            f"depth has shape {tuple(depth.shape)} but the window is {window.height}x{window.width}"
        )
    keep = (mask.detach() >= min_coverage) & (depth.detach() > 0)
    rows, cols = torch.nonzero(keep, as_tuple=True)
    z = depth[rows, cols]
    u = cols + window.x0
    v = rows + window.y0
    x = (u.to(depth.dtype) - intrinsics.cx) * z / intrinsics.fx
    y = (v.to(depth.dtype) - intrinsics.cy) * z / intrinsics.fy
    return LiftedPoints(
        torch.stack((x, y, z), dim=-1), mask[rows, cols], torch.stack((u, v), dim=-1)
    )


def lift(
    depth: torch.Tensor,
    mask: torch.Tensor,
    intrinsics: Intrinsics,
    min_coverage: float = 0.5,
    window: Window | None = None,
) -> torch.Tensor:
    """Camera-frame points ``(M, 3)`` of the rendered surface; see :func:`lift_weighted`."""
    return lift_weighted(depth, mask, intrinsics, min_coverage, window).points
