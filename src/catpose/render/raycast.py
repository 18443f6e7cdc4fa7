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

from catpose import backend
from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import check_faces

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


def _mitsuba_scene(vertices: np.ndarray, faces: np.ndarray):
    mi = backend.mitsuba()
    mesh = mi.Mesh(
        "object", len(vertices), len(faces), has_vertex_normals=False, has_vertex_texcoords=False
    )
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(vertices, dtype=np.float32).ravel())
    params["faces"] = mi.UInt(np.ascontiguousarray(faces, dtype=np.uint32).ravel())
    params.update()
    return mi.load_dict({"type": "scene", "object": mesh})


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
    mi = backend.mitsuba()
    h, w = intrinsics.height, intrinsics.width
    scene = _mitsuba_scene(vertices.detach().cpu().numpy(), faces.cpu().numpy())
    dirs = pixel_ray_directions(intrinsics, samples_per_axis).reshape(-1, 3).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(0.0, 0.0, 0.0), mi.Vector3f(dirs[:, 0], dirs[:, 1], dirs[:, 2]))
    hit = scene.ray_intersect_preliminary(ray, coherent=True)
    t = np.array(hit.t, dtype=np.float64)
    prim = np.array(hit.prim_index, dtype=np.int64)
    z = np.where(np.isfinite(t), t * dirs[:, 2], 0.0)
    valid = np.isfinite(t) & (z >= near) & (z <= far)
    z = np.where(valid, z, 0.0).reshape(-1, h, w)
    valid = valid.reshape(-1, h, w)
    hits = valid.sum(0)
    depth = np.where(hits > 0, z.sum(0) / np.maximum(hits, 1), 0.0)
    coverage = hits / valid.shape[0]
    centre = (valid.shape[0] - 1) // 2 if samples_per_axis % 2 else 0
    face = np.where(valid[centre], prim.reshape(-1, h, w)[centre], -1)
    return RaycastResult(
        torch.from_numpy(depth.astype(np.float32)),
        torch.from_numpy(coverage.astype(np.float32)),
        torch.from_numpy(face),
    )
