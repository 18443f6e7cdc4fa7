"""Soft rasterizer and point renderer: hard limit against Mitsuba, gradcheck, errors."""

import numpy as np
import pytest
import torch
import trimesh

from catpose.errors import InputError
from catpose.geometry import Intrinsics, TriangleMesh
from catpose.render import PointRenderer, SoftRasterizer, raycast_depth

CAMERA = Intrinsics(fx=110.0, fy=90.0, cx=30.3, cy=21.7, width=64, height=48)
TINY = Intrinsics(fx=20.0, fy=16.0, cx=3.7, cy=2.4, width=8, height=6)


@pytest.fixture(scope="module")
def box():
    mesh = trimesh.creation.box(extents=[0.3, 0.2, 0.25])
    mesh.apply_transform(trimesh.transformations.euler_matrix(0.4, 0.7, 0.2))
    mesh.apply_translation([0.05, -0.03, 1.0])
    return torch.tensor(mesh.vertices, dtype=torch.float64), torch.tensor(mesh.faces)


def test_hard_limit_is_mitsubas_point_sampled_z_buffer(box):
    v, f = box
    reference = raycast_depth(v.float(), f, CAMERA)  # Mitsuba, one ray per pixel centre
    out = SoftRasterizer(CAMERA, sigma=1e-7, gamma=1e-6).render(v, f)
    hit = reference.coverage > 0
    assert torch.equal(out.mask > 0.5, hit)
    assert float((out.depth[hit] - reference.depth[hit].double()).abs().max()) < 1e-4
    assert float(out.depth[~hit].abs().max()) == 0.0


def test_soft_edges_spread_coverage_and_keep_the_interior(box):
    v, f = box
    hard = SoftRasterizer(CAMERA, sigma=1e-7, gamma=1e-6).render(v, f)
    soft = SoftRasterizer(CAMERA, sigma=1.0, gamma=1e-4).render(v, f)
    partial = (soft.mask > 0.01) & (soft.mask < 0.99)
    assert partial.sum() > 50  # a soft band around the silhouette
    # Pixels 3+ pixels inside the hard silhouette are fully covered in the soft render too.
    deep = (-torch.nn.functional.max_pool2d(-hard.mask[None, None], 7, 1, 3))[0, 0] > 0.5
    assert deep.sum() > 100
    np.testing.assert_allclose(soft.mask[deep].detach().numpy(), 1.0, atol=1e-6)
    far_outside = torch.nn.functional.max_pool2d(hard.mask[None, None], 9, 1, 4)[0, 0] < 0.5
    assert float(soft.mask[far_outside].max()) < 1e-3


def test_static_geometry_adds_depth_and_not_mask(box):
    v, f = box
    wall = TriangleMesh(
        torch.tensor([[-5.0, -5, 1.5], [5, -5, 1.5], [5, 5, 1.5], [-5, 5, 1.5]]),
        torch.tensor([[0, 1, 2], [0, 2, 3]]),
    )
    out = SoftRasterizer(CAMERA, sigma=1e-7, gamma=1e-3, static_geometry=[wall]).render(v, f)
    # Away from the silhouette (a pixel centre can sit right on an edge) the wall shows.
    empty = torch.nn.functional.max_pool2d(out.mask[None, None], 3, 1, 1)[0, 0] < 0.5
    assert empty.sum() > 1500
    np.testing.assert_allclose(out.depth[empty].detach().numpy(), 1.5, atol=1e-9)
    assert float(out.coverage.min()) > 0.999


def test_gradcheck_on_a_tiny_image():
    vertices = torch.tensor(
        [[-0.05, -0.04, 0.5], [0.06, -0.03, 0.55], [0.0, 0.05, 0.45], [0.07, 0.05, 0.6]],
        dtype=torch.float64,
        requires_grad=True,
    )
    faces = torch.tensor([[0, 1, 2], [1, 3, 2]])
    renderer = SoftRasterizer(TINY, sigma=0.8, gamma=1e-2)

    def images(v):
        out = renderer.render(v, faces)
        return out.weighted_depth, out.mask

    assert torch.autograd.gradcheck(images, (vertices,), atol=1e-6)


def test_silhouette_gradients_are_finite_and_nonzero(box):
    v, f = box
    shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    out = SoftRasterizer(CAMERA, sigma=0.5).render(v + shift, f)
    u = torch.arange(CAMERA.width, dtype=torch.float64)
    (out.mask * u).sum().backward()  # only the silhouette moves this sideways
    assert torch.isfinite(shift.grad).all()
    assert float(shift.grad[0]) > 0  # moving right raises the mean column


def test_pair_budget_and_bad_input(box):
    v, f = box
    with pytest.raises(InputError, match="pairs"):
        SoftRasterizer(CAMERA, max_pairs=10).render(v, f)
    with pytest.raises(InputError, match="positive"):
        SoftRasterizer(CAMERA, sigma=0.0)
    with pytest.raises(InputError, match="NaN"):
        SoftRasterizer(CAMERA).render(torch.full((3, 3), float("nan")), torch.tensor([[0, 1, 2]]))
    behind = v * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    out = SoftRasterizer(CAMERA).render(behind, f)
    assert float(out.mask.abs().sum()) == 0.0


def test_point_renderer_depth_coverage_and_gradcheck():
    gen = torch.Generator().manual_seed(0)
    xy = torch.rand(4000, 2, generator=gen, dtype=torch.float64) * 0.2 - 0.1
    points = torch.cat([xy, torch.full((4000, 1), 1.0, dtype=torch.float64)], 1)
    out = PointRenderer(CAMERA, radius=0.004, sigma=0.3).render(points)
    covered = out.mask > 0.5
    np.testing.assert_allclose(out.depth[covered].numpy(), 1.0, atol=1e-9)
    # The square spans 0.2 m: 22 x 18 pixels at z = 1 (plus about a splat radius around).
    assert 22 * 18 <= int(covered.sum()) <= 24 * 20
    pts = torch.tensor(
        [[0.0, 0.0, 0.5], [0.02, -0.01, 0.6]], dtype=torch.float64, requires_grad=True
    )
    renderer = PointRenderer(TINY, radius=0.03, sigma=0.8, gamma=1e-2)
    assert torch.autograd.gradcheck(lambda p: renderer.render(p).weighted_depth, (pts,), atol=1e-6)
    with pytest.raises(InputError, match="faces=None"):
        renderer.render(pts, torch.tensor([[0, 1, 1]]))
