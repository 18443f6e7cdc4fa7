"""Robust plane fitting (RANSAC, then total least squares on the inliers)."""

from __future__ import annotations

from typing import NamedTuple

import torch

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry._checks import check_finite, check_tensor

__all__ = ["Plane", "PlaneFit", "fit_plane"]


class Plane(NamedTuple):
    """The plane ``normal . x + offset = 0``.

    Attributes:
        normal: ``(3,)`` unit normal.
        offset: Signed distance of the origin along ``normal`` (``> 0``: the origin is on
            the side the normal points to).
    """

    normal: torch.Tensor
    offset: float

    def distances(self, points: torch.Tensor) -> torch.Tensor:
        """``(N,)`` signed distances of ``(N, 3)`` points (positive on the normal's side)."""
        return points.to(self.normal.dtype) @ self.normal + self.offset


class PlaneFit(NamedTuple):
    """Outcome of :func:`fit_plane`.

    Attributes:
        plane: The fitted plane, its normal pointing to the side of the origin (for a
            camera-frame cloud: towards the camera).
        inliers: ``(N,)`` bool, the points the plane was last refitted to (within
            ``threshold`` of the plane before it).
        rms: Root mean squared distance of the inliers.
    """

    plane: Plane
    inliers: torch.Tensor
    rms: float


def _through(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Total-least-squares plane of ``(N, 3)`` points: ``(normal, centroid)``."""
    centroid = points.mean(0)
    _, _, vh = torch.linalg.svd(points - centroid, full_matrices=False)
    return vh[-1], centroid


def fit_plane(
    points: torch.Tensor,
    threshold: float,
    iterations: int = 200,
    generator: torch.Generator | None = None,
) -> PlaneFit:
    """The plane that the most points lie on, then refitted to them.

    RANSAC: ``iterations`` planes through 3 random points, each scored by the number of
    points within ``threshold``; the best is refitted by total least squares to its
    inliers, re-selecting them, until they no longer change (at most 5 refits).

    Args:
        points: ``(N, 3)`` points, ``N >= 3``.
        threshold: Inlier distance (same units as the points), ``> 0``.
        iterations: RANSAC samples (``>= 1``).
        generator: Random source (same seed, same plane).

    Returns:
        :class:`PlaneFit`.

    Raises:
        InputError: bad shape, non-finite points, ``threshold <= 0`` or ``iterations < 1``.
        DegenerateInputError: fewer than 3 points, or all samples collinear.
    """
    check_tensor(points, "points", (-1, 3))
    if points.dim() != 2:
        raise InputError(f"points must be (N, 3), got {tuple(points.shape)}")
    check_finite(points, "points")
    if not threshold > 0:
        raise InputError(f"threshold must be positive, got {threshold}")
    if iterations < 1:
        raise InputError(f"iterations must be at least 1, got {iterations}")
    n = points.shape[0]
    if n < 3:
        raise DegenerateInputError(f"a plane needs at least 3 points, got {n}")
    x = points.detach().to(torch.float64)
    picks = torch.randint(n, (iterations, 3), generator=generator)
    a, b, c = x[picks[:, 0]], x[picks[:, 1]], x[picks[:, 2]]
    normals = torch.linalg.cross(b - a, c - a)
    lengths = normals.norm(dim=-1)
    spans = (b - a).norm(dim=-1) * (c - a).norm(dim=-1)
    valid = lengths > 1e-9 * spans.clamp(min=1e-300)  # sine of the triangle's angle at a
    if not bool(valid.any()):
        raise DegenerateInputError("fit_plane: every sampled triple is collinear")
    normals = normals[valid] / lengths[valid, None]
    offsets = -(normals * a[valid]).sum(-1)
    counts = ((x @ normals.T + offsets).abs() <= threshold).sum(0)
    best = int(counts.argmax())
    normal, offset = normals[best], float(offsets[best])
    inliers = (x @ normal + offset).abs() <= threshold
    for _ in range(5):  # refit to the inliers until they stop changing
        normal, centroid = _through(x[inliers])
        offset = -float(normal @ centroid)
        again = (x @ normal + offset).abs() <= threshold
        if int(again.sum()) < 3 or bool((again == inliers).all()):
            break
        inliers = again
    if offset < 0:  # the origin's side
        normal, offset = -normal, -offset
    rms = float((x[inliers] @ normal + offset).pow(2).mean().sqrt())
    return PlaneFit(Plane(normal, offset), inliers, rms)
