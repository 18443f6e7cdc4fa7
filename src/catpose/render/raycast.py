"""Reference depth by ray casting with Mitsuba (primal only, no gradients).

Used for synthetic data and as the forward reference of the differentiable
renderers: one (or ``n x n`` regularly spaced) ray(s) per pixel from the camera
centre, in the OpenCV camera frame, with the pixel-centre convention of
:mod:`catpose.geometry.camera`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import check_faces
from catpose.render.edge_sampling import MitsubaRayCaster

__all__ = ["RaycastResult", "raycast_depth", "pixel_ray_directions"]


class RaycastResult(NamedTuple):
    """Ray-cast depth of a mesh.

    Attributes:
        depth: ``(H, W)`` float32 camera-space z in metres averaged over the pixel's
            rays that hit, 0 where none hit.
        coverage: ``(H, W)`` float32 fraction of the pixel's rays that hit.
        face_index: ``(H, W)`` int64 face hit by the pixel's central (or first) ray,
            -1 where it missed.
    """

    depth: torch.Tensor
    coverage: torch.Tensor
    face_index: torch.Tensor


def pixel_ray_directions(intrinsics: Intrinsics, samples_per_axis: int = 1) -> np.ndarray:
    """Unit ray directions through a regular ``n x n`` grid inside every pixel.

    Returns:
        ``(n*n, H, W, 3)`` float64 directions; sub-sample ``(i, j)`` sits at offset
        ``((j + 0.5) / n - 0.5, (i + 0.5) / n - 0.5)`` from the pixel centre.
    """
    n = int(samples_per_axis)
    if n < 1:
        raise InputError(f"samples_per_axis must be at least 1, got {samples_per_axis}")
    offsets = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.meshgrid(np.arange(intrinsics.height), np.arange(intrinsics.width), indexing="ij")
    out = np.empty((n * n, intrinsics.height, intrinsics.width, 3))
    for i, dy in enumerate(offsets):
        for j, dx in enumerate(offsets):
            d = np.stack(
                (
                    (u + dx - intrinsics.cx) / intrinsics.fx,
                    (v + dy - intrinsics.cy) / intrinsics.fy,
                    np.ones(u.shape),
                ),
                axis=-1,
            )
            out[i * n + j] = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def raycast_depth(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    intrinsics: Intrinsics,
    samples_per_axis: int = 1,
    near: float = 1e-3,
    far: float = 100.0,
) -> RaycastResult:
    """Depth of a mesh seen by a pinhole camera at the origin (OpenCV frame).

    Args:
        vertices: ``(V, 3)`` camera-frame vertices in metres.
        faces: ``(F, 3)`` integer faces.
        intrinsics: The camera.
        samples_per_axis: ``n`` for ``n x n`` rays per pixel (coverage resolution).
        near, far: Hits with z outside ``[near, far]`` are ignored.

    Returns:
        :class:`RaycastResult` (an empty render when the mesh is out of view).

    Raises:
        InputError: wrong shapes, NaN vertices, bad face indices or near/far.
    """
    check_tensor(vertices, "vertices", (3,))
    if vertices.dim() != 2 or vertices.shape[0] == 0:
        raise InputError(f"vertices must be a non-empty (V, 3) tensor, got {tuple(vertices.shape)}")
    check_finite(vertices, "vertices")
    faces = check_faces(faces, vertices.shape[0])
    if faces.shape[0] == 0:
        raise InputError("faces is empty: nothing to render")
    if not 0 < near < far:
        raise InputError(f"need 0 < near < far, got near={near}, far={far}")
    h, w = intrinsics.height, intrinsics.width
    caster = MitsubaRayCaster([(vertices.shape[0], faces.shape[0])])
    caster.update([vertices.detach()], [faces])
    dirs = torch.from_numpy(pixel_ray_directions(intrinsics, samples_per_axis).reshape(-1, 3))
    hit = caster.cast(
        torch.zeros_like(dirs), dirs, torch.full((dirs.shape[0],), far / float(dirs[:, 2].min()))
    )
    z = torch.where(hit.mesh >= 0, hit.t * dirs[:, 2], torch.zeros_like(hit.t))
    valid = (hit.mesh >= 0) & (z >= near) & (z <= far)
    z = torch.where(valid, z, torch.zeros_like(z)).reshape(-1, h, w)
    valid = valid.reshape(-1, h, w)
    hits = valid.sum(0)
    depth = torch.where(hits > 0, z.sum(0) / hits.clamp(min=1), torch.zeros_like(z[0]))
    coverage = hits.double() / valid.shape[0]
    centre = (valid.shape[0] - 1) // 2 if samples_per_axis % 2 else 0
    face = torch.where(valid[centre], hit.face.reshape(-1, h, w)[centre], -1)
    return RaycastResult(depth.float(), coverage.float(), face)
