"""A SoftRas-style soft rasterizer for depth, in pure torch (chunk-free, culled pairs).

For each triangle and each nearby pixel centre ``p`` (screen space, pixels): the
squared distance ``d^2`` from ``p`` to the projected triangle's *silhouette* edges
and the sign ``delta`` (+1 inside, -1 outside) give the soft coverage
``D = sigmoid(delta d^2 / sigma)``. Unlike SoftRas, edges shared with a neighbour
of the same facing (interior edges of the projected surface) are not softened: with
them, every pixel near an interior edge would be covered only ``1 - 0.5^2 = 0.75``
and gradients would appear at edges that are not silhouettes. Silhouette edges are
boundary edges and edges between a front- and a back-facing triangle;
the triangle's depth at ``p`` is the perspective-correct interpolation of its
vertex depths at the (clamped) barycentrics of ``p``. Coverages and depths
aggregate per pixel as in :mod:`catpose.render.soft_common`. As ``sigma`` and
``gamma`` go to 0 the render becomes a point-sampled z-buffer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from catpose.errors import InputError
from catpose.geometry.affine import Affine
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import TriangleMesh, edge_neighbours
from catpose.geometry.similarity import Similarity
from catpose.render.base import RenderOutput, Window, check_mesh_list, posed
from catpose.render.soft_common import (
    DEFAULT_MAX_PAIRS,
    enumerate_pixel_pairs,
    project_to_window,
    soft_aggregate,
)

__all__ = ["SoftRasterizer"]

_NEGLIGIBLE_LOGIT = math.log(1e4)  # sigmoid(-9.2) = 1e-4: beyond this a pair is dropped


def _segment_distance_sq(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance from points ``p`` to segments ``ab``; all ``(P, 2)``."""
    ab = b - a
    t = ((p - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp(min=1e-12)
    closest = a + t.clamp(0, 1)[:, None] * ab
    return ((p - closest) ** 2).sum(-1)


class SoftRasterizer:
    """Soft rasterization of triangle meshes to depth (the paper's renderer family).

    Args:
        intrinsics: The camera.
        sigma: Edge softness in squared pixels (SoftRas' sigma); ~0 gives hard edges.
        gamma: Depth softmax temperature relative to ``far - near``; ~0 gives a z-buffer.
        near, far: Faces with a vertex nearer than ``near`` are culled; ``far``
            normalises depth in the softmax.
        static_geometry: Meshes that occlude and add depth but carry no gradient.
        max_pairs: Memory bound on (pixel, face) pairs per render.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        sigma: float = 0.5,
        gamma: float = 1e-4,
        near: float = 0.05,
        far: float = 10.0,
        static_geometry: Sequence[TriangleMesh] = (),
        max_pairs: int = DEFAULT_MAX_PAIRS,
    ):
        if not isinstance(intrinsics, Intrinsics):
            raise InputError("intrinsics must be a catpose.geometry.Intrinsics")
        if not sigma > 0 or not gamma > 0:
            raise InputError(f"sigma and gamma must be positive, got {sigma}, {gamma}")
        if not 0 < near < far:
            raise InputError(f"need 0 < near < far, got near={near}, far={far}")
        self.intrinsics = intrinsics
        self.sigma, self.gamma = float(sigma), float(gamma)
        self.near, self.far = float(near), float(far)
        self.static_geometry = list(static_geometry)
        self.max_pairs = int(max_pairs)

    def render(
        self,
        vertices: torch.Tensor | Sequence[torch.Tensor],
        faces: torch.Tensor | Sequence[torch.Tensor],
        seed: int | None = None,
        window: Window | None = None,
        frame: Similarity | Affine | None = None,
    ) -> RenderOutput:
        """Render meshes to depth; same contract as :meth:`MitsubaDepthRenderer.render`.

        ``seed`` is accepted for interface compatibility (the render is deterministic).
        """
        del seed
        vertices = posed(vertices, frame)
        meshes = check_mesh_list(vertices, faces)
        dtype = torch.float64 if any(v.dtype == torch.float64 for v, _ in meshes) else torch.float32
        window = window or Window.full(self.intrinsics)
        all_v, all_f, dynamic, neighbours = [], [], [], []
        offset = face_offset = 0
        parts = [(v.to(dtype), f, True) for v, f in meshes]
        parts += [(m.vertices.detach().to(dtype), m.faces, False) for m in self.static_geometry]
        for v, f, is_dynamic in parts:
            all_v.append(v)
            all_f.append(f + offset)
            dynamic.append(torch.full((f.shape[0],), is_dynamic, dtype=torch.bool))
            across = edge_neighbours(f)
            neighbours.append(torch.where(across >= 0, across + face_offset, across))
            offset += v.shape[0]
            face_offset += f.shape[0]
        verts = torch.cat(all_v)
        return self._rasterize(
            verts, torch.cat(all_f), torch.cat(dynamic), torch.cat(neighbours), window
        )

    def _rasterize(
        self,
        verts: torch.Tensor,
        tri: torch.Tensor,
        is_dynamic: torch.Tensor,
        neighbours: torch.Tensor,
        window: Window,
    ) -> RenderOutput:
        h, w = window.height, window.width
        with torch.no_grad():
            # Facing: front faces have their (outward) normal towards the camera.
            v0, v1, v2 = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
            normal = torch.linalg.cross(v1 - v0, v2 - v0, dim=-1)
            front = (normal * (v0 + v1 + v2)).sum(-1) < 0
            across = neighbours.clamp(min=0)
            silhouette_edge = (neighbours < 0) | (front[across] != front[:, None])
        keep = (verts[:, 2][tri] > self.near).all(dim=1)
        tri, is_dynamic, silhouette_edge = tri[keep], is_dynamic[keep], silhouette_edge[keep]
        empty = verts.new_zeros(h, w)
        if tri.shape[0] == 0:
            zero = empty + 0.0 * verts.sum()  # keep the graph connected (zero gradient)
            return RenderOutput(zero, zero, zero, zero, window)
        safe = torch.where(verts[:, 2:3] > self.near, verts, torch.ones_like(verts))
        screen = project_to_window(safe, self.intrinsics, window)  # (V, 2)
        corners = screen[tri]  # (F, 3, 2)
        radius = math.sqrt(self.sigma * _NEGLIGIBLE_LOGIT)
        lo = corners.detach().amin(1) - radius
        hi = corners.detach().amax(1) + radius
        pairs = enumerate_pixel_pairs(lo, hi, window, self.max_pairs)
        if pairs.primitive.numel() == 0:
            zero = empty + 0.0 * verts.sum()
            return RenderOutput(zero, zero, zero, zero, window)
        a, b, c = corners[pairs.primitive].unbind(1)  # (P, 2) each
        p = torch.stack((pairs.u, pairs.v), dim=-1).to(verts.dtype)
        # Barycentrics of p (screen space) and inside test.
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        degenerate = area.detach().abs() < 1e-12
        area = torch.where(degenerate, torch.ones_like(area), area)
        w0 = (
            (b[:, 0] - p[:, 0]) * (c[:, 1] - p[:, 1]) - (b[:, 1] - p[:, 1]) * (c[:, 0] - p[:, 0])
        ) / area
        w1 = (
            (c[:, 0] - p[:, 0]) * (a[:, 1] - p[:, 1]) - (c[:, 1] - p[:, 1]) * (a[:, 0] - p[:, 0])
        ) / area
        w2 = 1 - w0 - w1
        bary = torch.stack((w0, w1, w2), dim=-1)
        inside = (bary.detach() >= 0).all(-1)
        # Distance to the silhouette edges only (edge k is opposite vertex k).
        edge_dist = torch.stack(
            (
                _segment_distance_sq(p, b, c),
                _segment_distance_sq(p, c, a),
                _segment_distance_sq(p, a, b),
            ),
            -1,
        )
        edge_dist = torch.where(
            silhouette_edge[pairs.primitive], edge_dist, torch.full_like(edge_dist, 1e12)
        )
        dist_sq = edge_dist.amin(-1)
        sign = torch.where(inside, 1.0, -1.0).to(verts.dtype)
        logit = sign * dist_sq / self.sigma
        logit = torch.where(degenerate, torch.full_like(logit, -1e4), logit)
        # Perspective-correct depth at the clamped barycentrics: 1/z is linear on screen.
        clamped = bary.clamp(min=0)
        clamped = clamped / clamped.sum(-1, keepdim=True).clamp(min=1e-12)
        inv_z = (clamped / verts[tri[pairs.primitive], 2]).sum(-1)
        depth = 1.0 / inv_z
        flat_depth, flat_mask, flat_cov = soft_aggregate(
            pairs.pixel,
            logit,
            depth,
            is_dynamic[pairs.primitive],
            h * w,
            self.gamma,
            self.near,
            self.far,
        )
        depth_img = flat_depth.reshape(h, w)
        cov_img = flat_cov.reshape(h, w)
        return RenderOutput(
            depth_img, flat_mask.reshape(h, w), cov_img, depth_img * cov_img, window
        )
