"""The tests' independent observation: trimesh ray casting of meshes in a pinhole camera.

Shared by the tests that observe a known shape at a known pose without catpose's own
renderers (importable because ``pyproject.toml`` puts ``tests/support`` on pytest's path).
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

__all__ = ["ray_cast_scene"]


def ray_cast_scene(meshes, camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth and the id of the first-hit mesh per pixel by trimesh ray casting.

    Args:
        meshes: ``[(vertices (V, 3), faces (F, 3)), ...]`` camera-frame torch tensors.
        camera: Anything with ``fx, fy, cx, cy, width, height`` (pixel centres at integer
            coordinates).

    Returns:
        ``(depth, owner)``: ``(H, W)`` z-depth (0: no hit), float64, and the index in
        ``meshes`` of the mesh hit first (-1: none).
    """
    from trimesh.ray.ray_triangle import RayMeshIntersector

    parts = [trimesh.Trimesh(v.numpy(), f.numpy(), process=False) for v, f in meshes]
    owner = np.concatenate([np.full(len(p.faces), i) for i, p in enumerate(parts)])
    scene = trimesh.util.concatenate(parts)
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(u.shape)], -1).reshape(-1, 3)  # fmt: skip
    triangles, ray_ids, hits = RayMeshIntersector(scene).intersects_id(
        np.zeros_like(rays), rays, multiple_hits=False, return_locations=True
    )
    depth = np.zeros(rays.shape[0])
    ids = np.full(rays.shape[0], -1)
    depth[ray_ids], ids[ray_ids] = hits[:, 2], owner[triangles]
    shape = (camera.height, camera.width)
    return torch.tensor(depth.reshape(shape)), torch.tensor(ids.reshape(shape))
