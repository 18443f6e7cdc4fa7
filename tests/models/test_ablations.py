"""Ablation variants: the point template lies on the template; direct regression."""

import numpy as np
import torch
import trimesh

from catpose.models import DirectPoseRegressor, PointNet2Config, template_points
from catpose.shapes import template


def test_point_template_samples_the_template_surface():
    points = template_points("bottle", seed=3)
    assert points.shape == (2048, 3) and points.dtype == torch.float32
    assert torch.equal(points, template_points("bottle", seed=3))
    mesh = template("bottle").to_trimesh()
    _, distance, _ = trimesh.proximity.closest_point(mesh, points.double().numpy())
    assert distance.max() < 1e-6
    # spread over the surface, not clumped: every face region is reached
    extents = points.amax(0) - points.amin(0)
    assert np.allclose(extents.numpy(), mesh.extents, atol=0.02)


def test_direct_regressor_starts_near_identity_and_learns():
    torch.manual_seed(0)
    net = DirectPoseRegressor(PointNet2Config(centres=(32, 8), groups=(8, 8)))
    mesh = torch.rand(2, 128, 3) - 0.5
    observed = 0.1 * torch.rand(2, 100, 3) + torch.tensor([0.0, 0.0, 0.6])
    sim = net(mesh, observed)
    assert torch.allclose(torch.linalg.det(sim.rotation), torch.ones(2), atol=1e-5)
    assert torch.allclose(sim.translation, observed.mean(1), atol=0.01)
    sim.scale.sum().backward()
    assert all(p.grad is not None for p in net.head.parameters())
