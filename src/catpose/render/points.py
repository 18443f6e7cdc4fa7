"""A soft point renderer: points as camera-facing discs (for the point-based ablation).

Each point ``c`` is a disc of radius ``radius`` metres facing the camera; at depth
``z`` it covers a circle of ``fx * radius / z`` pixels (an ellipse when fx != fy).
The soft coverage of a pixel at (anisotropy-corrected) distance ``delta`` from the
projected centre is ``sigmoid(sign(rho - delta) (rho - delta)^2 / sigma)`` and its
depth is the disc's ``z``; pixels aggregate as in :mod:`catpose.render.soft_common`.
"""

from __future__ import annotations

import math

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.affine import Affine
from catpose.geometry.camera import Intrinsics
from catpose.geometry.similarity import Similarity
from catpose.render.base import RenderOutput, Window, posed
from catpose.render.soft_common import (
    DEFAULT_MAX_PAIRS,
    enumerate_pixel_pairs,
    project_to_window,
    soft_aggregate,
)

__all__ = ["PointRenderer"]

_NEGLIGIBLE_LOGIT = math.log(1e4)


class PointRenderer:
    """Differentiable depth of a point cloud rendered as soft camera-facing splats.

    Args:
        intrinsics: The camera.
        radius: Splat radius in metres (about the point spacing).
        sigma: Edge softness in squared pixels.
        gamma: Depth softmax temperature relative to ``far - near``.
        near, far: Points nearer than ``near`` are culled; ``far`` normalises depth.
        max_pairs: Memory bound on (pixel, point) pairs per render.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        radius: float = 0.004,
        sigma: float = 0.5,
        gamma: float = 1e-4,
        near: float = 0.05,
        far: float = 10.0,
        max_pairs: int = DEFAULT_MAX_PAIRS,
    ):
        if not isinstance(intrinsics, Intrinsics):
            raise InputError("intrinsics must be a catpose.geometry.Intrinsics")
        if not radius > 0 or not sigma > 0 or not gamma > 0:
            raise InputError("radius, sigma and gamma must be positive")
        if not 0 < near < far:
            raise InputError(f"need 0 < near < far, got near={near}, far={far}")
        self.intrinsics = intrinsics
        self.radius, self.sigma, self.gamma = float(radius), float(sigma), float(gamma)
        self.near, self.far = float(near), float(far)
        self.max_pairs = int(max_pairs)

    def render(
        self,
        points: torch.Tensor,
        faces: torch.Tensor | None = None,
        seed: int | None = None,
        window: Window | None = None,
        frame: Similarity | Affine | None = None,
    ) -> RenderOutput:
        """Render ``(P, 3)`` camera-frame points; ``faces`` must be None (interface parity).

        Returns:
            :class:`RenderOutput` of the window, differentiable in ``points``.
        """
        del seed
        points = posed(points, frame)
        if faces is not None:
            raise InputError("the point renderer takes points only; pass faces=None")
        check_tensor(points, "points", (3,))
        if points.dim() != 2 or points.shape[0] == 0:
            raise InputError(f"points must be a non-empty (P, 3) tensor, got {tuple(points.shape)}")
        check_finite(points, "points")
        window = window or Window.full(self.intrinsics)
        h, w = window.height, window.width
        front = points[points[:, 2].detach() > self.near]
        if front.shape[0] == 0:
            zero = points.new_zeros(h, w) + 0.0 * points.sum()
            return RenderOutput(zero, zero, zero, zero, window)
        centre = project_to_window(front, self.intrinsics, window)  # (N, 2)
        rho = self.intrinsics.fx * self.radius / front[:, 2]  # pixels along u
        aspect = self.intrinsics.fx / self.intrinsics.fy  # v distances scaled to u pixels
        reach = rho.detach() + math.sqrt(self.sigma * _NEGLIGIBLE_LOGIT)
        half = torch.stack((reach, reach / aspect), dim=-1)
        pairs = enumerate_pixel_pairs(
            centre.detach() - half, centre.detach() + half, window, self.max_pairs
        )
        if pairs.primitive.numel() == 0:
            zero = points.new_zeros(h, w) + 0.0 * points.sum()
            return RenderOutput(zero, zero, zero, zero, window)
        c = centre[pairs.primitive]
        du = pairs.u.to(points.dtype) - c[:, 0]
        dv = (pairs.v.to(points.dtype) - c[:, 1]) * aspect
        delta = torch.sqrt(du * du + dv * dv + 1e-12)
        gap = rho[pairs.primitive] - delta
        logit = torch.sign(gap) * gap * gap / self.sigma
        depth = front[pairs.primitive, 2]
        dynamic = torch.ones_like(depth, dtype=torch.bool)
        flat_depth, flat_mask, flat_cov = soft_aggregate(
            pairs.pixel, logit, depth, dynamic, h * w, self.gamma, self.near, self.far
        )
        depth_img = flat_depth.reshape(h, w)
        cov_img = flat_cov.reshape(h, w)
        return RenderOutput(
            depth_img, flat_mask.reshape(h, w), cov_img, depth_img * cov_img, window
        )
