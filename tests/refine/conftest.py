"""Fixtures of the refinement tests: a small camera and observations ray cast by trimesh
(the oracle: an observation whose pose is known exactly)."""

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from catpose.geometry import Intrinsics, Similarity, TriangleMesh

CAMERA = Intrinsics(150.0, 148.0, 63.5, 47.5, 128, 96)


def ray_cast(mesh: TriangleMesh, pose: Similarity, camera: Intrinsics = CAMERA) -> torch.Tensor:
    """``(N, 3)`` camera-frame points where pixel-centre rays first hit the posed mesh."""
    posed = trimesh.Trimesh(pose.apply(mesh.vertices.double()).numpy(), mesh.faces.numpy(),
                            process=False)  # fmt: skip
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy,
                     np.ones(u.shape)], -1).reshape(-1, 3)  # fmt: skip
    hits, ray_ids, _ = RayMeshIntersector(posed).intersects_location(
        np.zeros_like(rays), rays, multiple_hits=False
    )
    assert len(ray_ids) > 300
    return torch.tensor(hits)


@pytest.fixture(scope="session")
def camera() -> Intrinsics:
    return CAMERA


@pytest.fixture(scope="session")
def observe():
    """``observe(mesh, pose)``: the trimesh ray-cast observation of ``mesh`` at ``pose``."""
    return ray_cast
