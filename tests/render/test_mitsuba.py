"""The differentiable Mitsuba depth renderer.

Oracles: trimesh ray casting (box-filtered with a regular sub-pixel grid built here)
for the forward pass; central finite differences of high-spp forward renders, and a
hand-worked analytic derivative for an axis-aligned quad, for gradients.
"""

import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from catpose import backend
from catpose.errors import InputError
from catpose.geometry import Intrinsics, TriangleMesh, axis_angle_to_matrix
from catpose.render import MitsubaDepthRenderer, Window, lift, lift_weighted

CAMERA = Intrinsics(fx=110.0, fy=90.0, cx=30.3, cy=21.7, width=64, height=48)
# An axis-aligned quad at z = 1 whose edges project onto pixel centres (columns 19 and
# 44, rows 14 and 31), so that finite differences with eps = 3 mm (0.33 px) never move
# an edge into another pixel.
X0, X1 = (19 - CAMERA.cx) / CAMERA.fx, (44 - CAMERA.cx) / CAMERA.fx
Y0, Y1 = (14 - CAMERA.cy) / CAMERA.fy, (31 - CAMERA.cy) / CAMERA.fy
QUAD = torch.tensor(
    [[X0, Y0, 1.0], [X1, Y0, 1.0], [X1, Y1, 1.0], [X0, Y1, 1.0]], dtype=torch.float64
)
ESTIMATORS = ["edge", "projective"]
QUAD_FACES = torch.tensor([[0, 1, 2], [0, 2, 3]])
WALL = TriangleMesh(
    torch.tensor([[-5.0, -5, 1.5], [5, -5, 1.5], [5, 5, 1.5], [-5, 5, 1.5]]),
    torch.tensor([[0, 1, 2], [0, 2, 3]]),
)


def _smooth_weights(intr=CAMERA):
    v, u = torch.meshgrid(
        torch.arange(intr.height, dtype=torch.float64),
        torch.arange(intr.width, dtype=torch.float64),
        indexing="ij",
    )
    return 1.0 + 0.03 * u + 0.5 * torch.sin(u / 7.0) + 0.02 * v * torch.cos(v / 9.0)


def _oracle_render(mesh, intr, n=6):
    """Box-filtered coverage and mean z from trimesh ray casting on an n x n grid."""
    offsets = (np.arange(n) + 0.5) / n - 0.5
    v, u = np.mgrid[0 : intr.height, 0 : intr.width]
    dirs = []
    for dy in offsets:
        for dx in offsets:
            d = np.stack(
                [(u + dx - intr.cx) / intr.fx, (v + dy - intr.cy) / intr.fy, np.ones(u.shape)], -1
            )
            dirs.append(d.reshape(-1, 3))
    dirs = np.concatenate(dirs)
    locations, ray_index, _ = RayMeshIntersector(mesh).intersects_location(
        np.zeros_like(dirs), dirs, multiple_hits=False
    )
    z = np.zeros(len(dirs))
    hit = np.zeros(len(dirs))
    z[ray_index] = locations[:, 2]
    hit[ray_index] = 1
    z = z.reshape(n * n, intr.height, intr.width)
    hit = hit.reshape(n * n, intr.height, intr.width)
    coverage = hit.mean(0)
    depth = np.where(coverage > 0, z.sum(0) / np.maximum(hit.sum(0), 1), 0.0)
    return depth, coverage


@pytest.fixture(scope="module")
def box_mesh():
    mesh = trimesh.creation.box(extents=[0.3, 0.2, 0.25])
    mesh.apply_transform(trimesh.transformations.euler_matrix(0.4, 0.7, 0.2))
    mesh.apply_translation([0.05, -0.03, 1.0])
    return mesh


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_depth_and_coverage_match_box_filtered_ray_casting(box_mesh, estimator):
    renderer = MitsubaDepthRenderer(CAMERA, spp=64, estimator=estimator)
    out = renderer.render(
        torch.tensor(box_mesh.vertices, dtype=torch.float32), torch.tensor(box_mesh.faces), seed=0
    )
    depth, coverage = _oracle_render(box_mesh, CAMERA)
    interior = (coverage == 1.0) & (out.mask.numpy() > 0.9999)
    assert interior.sum() > 300
    err = np.abs(out.depth.numpy()[interior] - depth[interior])
    assert err.mean() < 1e-4
    assert abs(out.mask.sum().item() - coverage.sum()) < 0.005 * coverage.sum()
    assert np.abs(out.mask.numpy() - coverage).mean() < 0.01
    # Without static geometry the object coverage is the total coverage.
    assert torch.equal(out.mask, out.coverage)
    np.testing.assert_allclose(
        out.weighted_depth.numpy(), (out.depth * out.coverage).numpy(), atol=1e-5
    )


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_static_geometry_occludes_and_adds_depth_but_not_mask(box_mesh, estimator):
    renderer = MitsubaDepthRenderer(CAMERA, spp=16, static_geometry=[WALL], estimator=estimator)
    out = renderer.render(
        torch.tensor(box_mesh.vertices, dtype=torch.float32), torch.tensor(box_mesh.faces), seed=0
    )
    background = out.mask.numpy() == 0
    assert background.sum() > 1000
    np.testing.assert_allclose(out.depth.numpy()[background], 1.5, atol=1e-5)
    assert (out.coverage.numpy() == 1).all()
    _, coverage = _oracle_render(box_mesh, CAMERA, n=4)
    assert abs(out.mask.sum().item() - coverage.sum()) < 0.01 * coverage.sum()


def _quad_loss(renderer, shift, seed, field="weighted_depth", weights=None):
    out = renderer.render(QUAD + shift, QUAD_FACES, seed=seed)
    weights = _smooth_weights() if weights is None else weights
    return (getattr(out, field).double() * weights).sum()


def _ad_gradient(renderer, loss, seeds=(0, 1)):
    grads = []
    for seed in seeds:
        shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        loss(renderer, shift, seed).backward()
        grads.append(shift.grad)
    return torch.stack(grads).mean(0)


def _fd_gradient(loss, static=(), eps=0.003):
    reference = MitsubaDepthRenderer(CAMERA, spp=1024, boundary=False, static_geometry=list(static))
    out = []
    for axis in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[axis] = eps
        out.append(float(loss(reference, e, 11) - loss(reference, -e, 11)) / (2 * eps))
    return torch.tensor(out, dtype=torch.float64)


def _analytic_quad_tx_gradient(weights):
    """d/dtx of sum_pixels W * coverage * z for the axis-aligned quad (hand-worked).

    Coverage of pixel (u, v) = overlap([u-.5, u+.5], [u0, u1]) * overlap([v-.5, v+.5], [v0, v1]);
    moving the quad by tx moves both edges by fx * tx / z pixels.
    """
    z = 1.0
    u0, u1 = CAMERA.fx * X0 + CAMERA.cx, CAMERA.fx * X1 + CAMERA.cx
    v0, v1 = CAMERA.fy * Y0 + CAMERA.cy, CAMERA.fy * Y1 + CAMERA.cy
    rows = np.arange(CAMERA.height)
    overlap_v = np.clip(np.minimum(rows + 0.5, v1) - np.maximum(rows - 0.5, v0), 0, None)
    w = weights.numpy()
    left, right = int(round(u0)), int(round(u1))
    return CAMERA.fx / z * z * float((overlap_v * (w[:, right] - w[:, left])).sum())


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("with_wall", [False, True])
def test_sideways_silhouette_gradient_matches_finite_differences(with_wall, estimator):
    static = [WALL] if with_wall else []
    renderer = MitsubaDepthRenderer(
        CAMERA, spp=16, silhouette_spp=64, static_geometry=static, estimator=estimator
    )
    ad = _ad_gradient(renderer, _quad_loss)
    fd = _fd_gradient(_quad_loss, static)
    for axis in range(3):
        assert abs(float(ad[axis] - fd[axis])) < 0.05 * abs(float(fd[axis])), (axis, ad, fd)
    if not with_wall:
        analytic = _analytic_quad_tx_gradient(_smooth_weights())
        assert abs(float(ad[0]) - analytic) < 0.03 * abs(analytic)
        assert abs(float(fd[0]) - analytic) < 0.02 * abs(analytic)


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_interior_only_gradients_miss_the_silhouette_term(estimator):
    interior = MitsubaDepthRenderer(CAMERA, spp=16, boundary=False, estimator=estimator)
    ad = _ad_gradient(interior, _quad_loss, seeds=(0,))
    fd = _fd_gradient(_quad_loss)
    # A fronto-parallel quad moved sideways changes no hit's depth: only its
    # silhouette moves, so the interior estimator returns exactly zero ...
    assert abs(float(ad[0])) < 1e-9 and abs(float(ad[1])) < 1e-9
    assert abs(float(fd[0])) > 100 and abs(float(fd[1])) > 100
    # ... and along z it has the interior part only, d/dz of z over the covered area:
    # sum W * coverage, with the coverage worked out from the quad's projected edges.
    analytic_interior = float((_smooth_weights().numpy() * _analytic_quad_coverage()).sum())
    assert abs(float(ad[2]) - analytic_interior) < 0.02 * analytic_interior
    assert abs(float(ad[2]) - float(fd[2])) > 0.5 * abs(float(fd[2]))


def _analytic_quad_coverage():
    """Box-filtered coverage of the quad: overlap of the pixel square with its projection."""
    u0, u1 = CAMERA.fx * X0 + CAMERA.cx, CAMERA.fx * X1 + CAMERA.cx
    v0, v1 = CAMERA.fy * Y0 + CAMERA.cy, CAMERA.fy * Y1 + CAMERA.cy
    cols, rows = np.arange(CAMERA.width), np.arange(CAMERA.height)
    ou = np.clip(np.minimum(cols + 0.5, u1) - np.maximum(cols - 0.5, u0), 0, None)
    ov = np.clip(np.minimum(rows + 0.5, v1) - np.maximum(rows - 0.5, v0), 0, None)
    return ov[:, None] * ou[None, :]


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_sphere_silhouette_gradient_matches_finite_differences(estimator):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.12)
    base = torch.tensor(sphere.vertices, dtype=torch.float64) + torch.tensor(
        [0.02, 0.01, 0.9], dtype=torch.float64
    )
    faces = torch.tensor(sphere.faces)

    def loss(renderer, shift, seed):
        out = renderer.render(base + shift, faces, seed=seed)
        return (out.mask.double() * _smooth_weights()).sum()

    renderer = MitsubaDepthRenderer(CAMERA, spp=16, silhouette_spp=64, estimator=estimator)
    ad = _ad_gradient(renderer, loss)
    fd = _fd_gradient(loss)
    for axis in range(3):
        assert abs(float(ad[axis] - fd[axis])) < 0.05 * abs(float(fd[axis])), (axis, ad, fd)


def test_gradients_reach_similarity_parameters_and_vertex_offsets():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    template = torch.tensor(sphere.vertices, dtype=torch.float64)
    faces = torch.tensor(sphere.faces)
    scale = torch.tensor(0.25, dtype=torch.float64, requires_grad=True)
    axis_angle = torch.tensor([0.1, 0.2, -0.1], dtype=torch.float64, requires_grad=True)
    translation = torch.tensor([0.01, 0.0, 0.9], dtype=torch.float64, requires_grad=True)
    offsets = torch.zeros_like(template, requires_grad=True)
    renderer = MitsubaDepthRenderer(CAMERA, spp=4)
    vertices = scale * (template + offsets) @ axis_angle_to_matrix(axis_angle).T + translation
    out = renderer.render(vertices, faces, seed=0)
    (out.weighted_depth.double() * _smooth_weights()).sum().backward()
    for leaf in (scale, axis_angle, translation, offsets):
        assert (
            leaf.grad is not None and torch.isfinite(leaf.grad).all() and leaf.grad.abs().sum() > 0
        )
    assert offsets.grad.abs().sum(-1).gt(0).sum() > 50  # many vertices receive gradient


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_several_meshes_changing_sizes_and_no_recompilation(box_mesh, estimator):
    dr = backend.drjit()
    renderer = MitsubaDepthRenderer(CAMERA, spp=16, estimator=estimator)
    box_v = torch.tensor(box_mesh.vertices, dtype=torch.float32)
    box_f = torch.tensor(box_mesh.faces)
    sphere = trimesh.creation.icosphere(2, radius=0.08)
    sphere.apply_translation([-0.15, 0.1, 0.8])
    sph_v, sph_f = torch.tensor(sphere.vertices, dtype=torch.float32), torch.tensor(sphere.faces)
    both = renderer.render([box_v, sph_v], [box_f, sph_f], seed=0)
    combined = trimesh.util.concatenate([box_mesh, sphere])
    depth, coverage = _oracle_render(combined, CAMERA, n=4)
    interior = (coverage == 1.0) & (both.mask.numpy() > 0.9999)
    assert np.abs(both.depth.numpy()[interior] - depth[interior]).mean() < 5e-4
    # A different vertex count in the same renderer: still right.
    small = trimesh.creation.icosphere(1, radius=0.1)
    small.apply_translation([0.0, 0.0, 0.7])
    out = renderer.render(
        torch.tensor(small.vertices, dtype=torch.float32), torch.tensor(small.faces), seed=1
    )
    _, cov_small = _oracle_render(small, CAMERA, n=4)
    assert abs(out.mask.sum().item() - cov_small.sum()) < 0.01 * cov_small.sum()
    # Same sizes again, other positions: every kernel comes from the cache.
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        moved = box_v + torch.tensor([0.01, 0.0, 0.0])
        out = renderer.render([moved, sph_v], [box_f, sph_f], seed=2)
        out.depth.sum().item()
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [
        (e["size"], e["operation_count"])
        for e in history
        if e["type"] == dr.KernelType.JIT and not e["cache_hit"]
    ]
    assert history and not compiled, compiled


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_window_render_equals_the_crop_of_the_full_render(box_mesh, estimator):
    renderer = MitsubaDepthRenderer(CAMERA, spp=64, estimator=estimator)
    v, f = torch.tensor(box_mesh.vertices, dtype=torch.float32), torch.tensor(box_mesh.faces)
    full = renderer.render(v, f, seed=0)
    window = Window(20, 10, 24, 20)
    part = renderer.render(v, f, seed=0, window=window)
    assert part.depth.shape == (20, 24)
    crop = window.crop(full.depth)
    both = (window.crop(full.mask) > 0.9999) & (part.mask > 0.9999)
    assert both.sum() > 200
    assert (part.depth[both] - crop[both]).abs().mean() < 1e-4
    assert abs(part.mask.sum().item() - window.crop(full.mask).sum().item()) < 1.0
    # Lifting the window gives the same points as lifting the full image there.
    pts_part = lift(part.depth, part.mask, CAMERA, min_coverage=0.9999, window=window)
    lifted_full = lift_weighted(full.depth, full.mask, CAMERA, min_coverage=0.9999)
    inside = (
        (lifted_full.pixels[:, 0] >= 20) & (lifted_full.pixels[:, 0] < 44)
        & (lifted_full.pixels[:, 1] >= 10) & (lifted_full.pixels[:, 1] < 30)
    )  # fmt: skip
    assert abs(len(pts_part) - int(inside.sum())) <= 3
    assert float((pts_part.mean(0) - lifted_full.points[inside].mean(0)).norm()) < 1e-3


def test_lift_recovers_the_plane_and_keeps_gradients_finite():
    shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    out = MitsubaDepthRenderer(CAMERA, spp=16).render(QUAD + shift, QUAD_FACES, seed=0)
    lifted = lift_weighted(out.depth, out.mask, CAMERA, min_coverage=0.5)
    np.testing.assert_allclose(lifted.points[:, 2].detach().numpy(), 1.0, atol=1e-5)
    x, y = lifted.points[:, 0].detach().numpy(), lifted.points[:, 1].detach().numpy()
    margin = 1.0 / CAMERA.fx
    assert x.min() > X0 - margin and x.max() < X1 + margin
    assert y.min() > Y0 - 1.0 / CAMERA.fy and y.max() < Y1 + 1.0 / CAMERA.fy
    (lifted.points.sum() + lifted.weights.sum()).backward()
    assert torch.isfinite(shift.grad).all() and shift.grad.abs().sum() > 0


def test_bad_input_and_meshes_behind_the_camera():
    renderer = MitsubaDepthRenderer(CAMERA, spp=1)
    with pytest.raises(InputError, match="NaN"):
        renderer.render(torch.full((3, 3), float("nan")), torch.tensor([[0, 1, 2]]))
    with pytest.raises(InputError, match="out of range"):
        renderer.render(torch.zeros(3, 3), torch.tensor([[0, 1, 7]]))
    with pytest.raises(InputError, match="empty"):
        renderer.render(torch.zeros(3, 3), torch.zeros((0, 3), dtype=torch.int64))
    with pytest.raises(InputError, match="non-empty"):
        renderer.render(torch.zeros(0, 3), torch.zeros((0, 3), dtype=torch.int64))
    with pytest.raises(InputError, match="float32 or float64"):
        renderer.render(torch.zeros(3, 3, dtype=torch.int64), torch.tensor([[0, 1, 2]]))
    with pytest.raises(InputError, match="shape"):
        renderer.render(torch.zeros(3, 2), torch.tensor([[0, 1, 2]]))
    with pytest.raises(InputError):
        MitsubaDepthRenderer(CAMERA, spp=0)
    behind = (QUAD * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)).requires_grad_()
    out = renderer.render(behind, QUAD_FACES)
    assert float(out.depth.detach().abs().sum()) == 0.0 and float(out.mask.detach().sum()) == 0.0
    out.weighted_depth.sum().backward()
    assert torch.isfinite(behind.grad).all()
    assert math.isfinite(float(out.depth.detach().sum()))


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_mesh_crossing_the_camera_plane_keeps_gradients_finite(estimator):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    vertices = torch.tensor(sphere.vertices, dtype=torch.float64)
    vertices[0] = torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64)  # a vertex exactly on z = 0
    leaf = (vertices + torch.tensor([0.0, 0.0, 0.2], dtype=torch.float64)).requires_grad_()
    out = MitsubaDepthRenderer(CAMERA, spp=4, estimator=estimator).render(
        leaf, torch.tensor(sphere.faces), seed=0
    )
    (out.weighted_depth.double() * _smooth_weights()).sum().backward()
    assert torch.isfinite(out.depth).all() and torch.isfinite(leaf.grad).all()
    assert float(out.mask.detach().sum()) > 0


@pytest.mark.parametrize("field", ["weighted_depth", "depth"])
def test_forward_mode_derivatives_match_finite_differences(field):
    """The edge estimator in torch forward mode (dual tensors, as the gradient study's
    derivative images use it) against central finite differences, for the weighted depth
    and the depth, with a wall behind the quad (so that depth = weighted / coverage
    changes at the silhouette)."""
    import torch.autograd.forward_ad as forward_ad

    renderer = MitsubaDepthRenderer(CAMERA, spp=16, static_geometry=[WALL])

    def loss(renderer_, shift, seed):
        return _quad_loss(renderer_, shift, seed, field)

    fd = _fd_gradient(loss, [WALL])
    for axis in range(3):
        tangent = torch.zeros(3, dtype=torch.float64)
        tangent[axis] = 1.0
        values = []
        for seed in (0, 1):
            with forward_ad.dual_level():
                shift = forward_ad.make_dual(torch.zeros(3, dtype=torch.float64), tangent)
                out = renderer.render(QUAD + shift, QUAD_FACES, seed=seed)
                image = forward_ad.unpack_dual(getattr(out, field)).tangent
            values.append(float((image.double() * _smooth_weights()).sum()))
        derivative = sum(values) / len(values)
        assert abs(derivative - float(fd[axis])) < 0.05 * abs(float(fd[axis])) + 1e-6, (
            axis,
            derivative,
            fd,
        )


def test_image_assembly_backward_equals_adding_the_contributions_in_torch():
    """The renderer's images take their derivatives from zero-valued per-pixel
    contributions; its custom backward (reading gradients at the contributing pixels
    only) must equal autograd through plainly adding them to the images and forming the
    depth, for losses on all four images, with repeated pixels, uncovered pixels and
    coverage below the depth's clamp."""
    from catpose.render.edge_sampling import _assembled_in_torch, _ZeroValuedContributions

    gen = torch.Generator().manual_seed(3)
    pixels = 50
    cover = torch.rand(pixels, generator=gen, dtype=torch.float64)
    cover[:10] = 0.0  # uncovered
    cover[10:12] = 1e-8  # below the clamp
    weighted = cover * (0.5 + torch.rand(pixels, generator=gen, dtype=torch.float64))
    obj = cover * (torch.rand(pixels, generator=gen, dtype=torch.float64) > 0.3)
    depth = torch.where(cover > 0, weighted / cover.clamp(min=1e-6), torch.zeros_like(cover))
    base = torch.stack((obj, cover, weighted, depth))
    pixel = torch.randint(0, pixels, (200,), generator=gen)
    loss_weights = torch.randn(4, pixels, generator=gen, dtype=torch.float64)

    def gradient(assemble):
        values = torch.zeros(3, pixel.shape[0], dtype=torch.float64, requires_grad=True)
        outputs = assemble(values)
        for got, expected in zip(outputs, base, strict=True):
            assert torch.equal(got.detach(), expected)  # zero-valued: the images unchanged
        sum((w * o).sum() for w, o in zip(loss_weights, outputs, strict=True)).backward()
        return values.grad

    fast = gradient(lambda v: _ZeroValuedContributions.apply(v, pixel, (base,)))
    plain = gradient(lambda v: _assembled_in_torch(v, pixel, base))
    assert torch.allclose(fast, plain, rtol=1e-12, atol=1e-12)
    assert fast.abs().sum() > 0


def test_joined_subgraph_backward_runs_single_threaded_and_equals_plain_autograd():
    """The renderer differentiates its derivative-carrying graph (built on detached
    copies of the vertices) inside ``serial_torch``; the gradients must equal autograd
    straight through the same graph, also on a second backward with retain_graph."""
    from catpose.render.edge_sampling import _SerialSubgraph

    seen = []

    class Spy(torch.autograd.Function):
        @staticmethod
        def forward(ctx, x):
            return x.clone()

        @staticmethod
        def backward(ctx, grad):
            seen.append(torch.get_num_threads())
            return grad

    def graph(a, b):
        return torch.stack((Spy.apply(a).sin().sum(0), (a * b).sum(0) ** 2))

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(7, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    b = torch.randn(7, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(2, 3, generator=gen, dtype=torch.float64)
    (graph(a, b) * weights).sum().backward()
    plain = (a.grad.clone(), b.grad.clone())
    a.grad = b.grad = None
    outer_threads = torch.get_num_threads()

    leaves = [a.detach().requires_grad_(), b.detach().requires_grad_()]
    joined = _SerialSubgraph.apply((graph(*leaves), leaves), a, b)
    loss = (joined * weights).sum()
    seen.clear()
    loss.backward(retain_graph=True)
    assert torch.allclose(a.grad, plain[0], rtol=1e-12) and torch.allclose(b.grad, plain[1])
    assert seen == [1] and torch.get_num_threads() == outer_threads
    loss.backward()  # the inner graph is kept with the node: gradients add up
    assert torch.allclose(a.grad, 2 * plain[0], rtol=1e-12)


def test_listed_hits_lie_on_their_faces_with_jittered_rays(box_mesh):
    """The primary pass lists each dynamic hit's pixel, face, depth and ray direction;
    the direction is rebuilt from the ray's index after the trace, so depth x direction
    must land on the listed face (inside the triangle, on its plane) of the mesh, with
    stratified jittered rays at several samples per pixel and the window offset."""
    from catpose.render.edge_sampling import MitsubaRayCaster

    v = torch.tensor(box_mesh.vertices, dtype=torch.float32)
    f = torch.tensor(box_mesh.faces)
    caster = MitsubaRayCaster([(v.shape[0], f.shape[0])])
    caster.update([v], [f])
    window = Window(12, 6, 40, 34)
    hits = caster.primary(CAMERA, window, 4, 1e-3, 10.0, seed=5, with_hits=True)
    assert hits.pixel.numel() > 500 and hits.pixel.dtype == torch.int64
    assert bool((hits.direction[:, 2] == 1).all())
    points = hits.direction * hits.depth[:, None]
    corners = torch.tensor(box_mesh.vertices)[f[hits.face]]  # (N, 3, 3)
    p0, p1, p2 = corners.unbind(1)
    normal = torch.linalg.cross(p1 - p0, p2 - p0, dim=-1)
    normal = normal / normal.norm(dim=-1, keepdim=True)
    assert float(((points - p0) * normal).sum(-1).abs().max()) < 2e-5
    # barycentric coordinates of the hit in its face
    e1, e2, q = p1 - p0, p2 - p0, points - p0
    d11, d12, d22 = (e1 * e1).sum(-1), (e1 * e2).sum(-1), (e2 * e2).sum(-1)
    q1, q2 = (q * e1).sum(-1), (q * e2).sum(-1)
    det = d11 * d22 - d12**2
    beta, gamma = (d22 * q1 - d12 * q2) / det, (d11 * q2 - d12 * q1) / det
    assert float(torch.stack((beta, gamma, 1 - beta - gamma)).min()) > -1e-4
    # the pixel is the one the point projects into (jitter keeps it inside its pixel)
    u = CAMERA.fx * points[:, 0] / points[:, 2] + CAMERA.cx
    w = CAMERA.fy * points[:, 1] / points[:, 2] + CAMERA.cy
    col = torch.floor(u + 0.5).long() - window.x0
    row = torch.floor(w + 0.5).long() - window.y0
    assert torch.equal(row * window.width + col, hits.pixel)
    # coverage counts the hits: 4 rays per pixel, a quarter each
    counted = torch.bincount(hits.pixel, minlength=window.width * window.height).double() / 4
    assert torch.allclose(hits.object_coverage.double(), counted, atol=1e-6)


@pytest.mark.parametrize("width", [1, 3, 64, 640, 1920, 4093, 8192])
def test_row_and_column_equal_integer_division(width):
    """The primary pass splits ray indices into rows and columns with a float32 quotient
    corrected by one; it must equal integer division everywhere, also at row ends and
    beyond float32's exact integers."""
    from catpose.render.edge_sampling import _row_and_column

    mi, dr = backend.mitsuba(), backend.drjit()
    ends = np.arange(1, 4000, dtype=np.int64) * width
    pixels = np.unique(
        np.concatenate(
            (np.arange(20000), ends - 1, ends, ends + 1, np.arange(2**24 - 5000, 2**24 + 5000))
        )
    )
    pixels = pixels[(pixels >= 0) & (pixels < 2**31)].astype(np.uint32)
    row, col = _row_and_column(mi, dr, mi.UInt32(pixels), width)
    assert np.array_equal(row.numpy(), pixels // width)
    assert np.array_equal(col.numpy(), pixels % width)


def _frame(angle, translation, scale):
    from catpose.geometry import Similarity

    rotation = axis_angle_to_matrix(torch.tensor(angle, dtype=torch.float64))
    t = torch.tensor(translation, dtype=torch.float64)
    return Similarity(torch.tensor(scale, dtype=torch.float64), rotation, t)


def _count_rebuilds(monkeypatch) -> list[bool]:
    """Record, for every :meth:`MitsubaRayCaster.update`, whether it reloaded vertices."""
    from catpose.render.edge_sampling import MitsubaRayCaster

    builds, original = [], MitsubaRayCaster.update

    def counting(self, *args, **kwargs):
        before = list(self._positions)
        original(self, *args, **kwargs)
        builds.append(any(a is not b for a, b in zip(before, self._positions, strict=True)))

    monkeypatch.setattr(MitsubaRayCaster, "update", counting)
    return builds


def _offset_box():
    """A box off its centre: trimesh mesh, ``(V, 3)`` float64 vertices, faces."""
    box = trimesh.creation.box(extents=[1.0, 0.7, 0.8])
    box.apply_translation([0.1, 0.0, -0.05])
    return box, torch.tensor(box.vertices, dtype=torch.float64), torch.tensor(box.faces)


def _assert_renders_like_ray_casting(out, moved):
    """``out`` against trimesh ray casting of the explicitly moved mesh."""
    depth, coverage = _oracle_render(moved, CAMERA)
    interior = (coverage == 1.0) & (out.mask.numpy() > 0.9999)
    assert interior.sum() > 200
    assert np.abs(out.depth.numpy()[interior] - depth[interior]).mean() < 1e-4
    assert np.abs(out.mask.numpy() - coverage).mean() < 0.01


def test_render_through_a_frame_matches_ray_casting_the_posed_mesh_without_rebuilds(monkeypatch):
    """``render(object_vertices, frame=pose)`` draws the mesh where ``pose`` puts it
    (trimesh ray casting of the posed mesh is the oracle) for several poses, while the
    BVH is built once: only the rays are taken into the object's frame."""
    box, vertices, faces = _offset_box()
    renderer = MitsubaDepthRenderer(CAMERA, spp=64)
    builds = _count_rebuilds(monkeypatch)
    for angle, translation, scale in [
        ([0.4, 0.7, 0.2], [0.05, -0.03, 1.0], 0.28),
        ([0.1, -0.5, 0.3], [-0.02, 0.02, 0.9], 0.25),
        ([-0.3, 1.2, 0.0], [0.0, 0.01, 1.1], 0.31),
    ]:
        frame = _frame(angle, translation, scale)
        out = renderer.render(vertices, faces, seed=0, frame=frame)
        moved = box.copy()
        moved.vertices = frame.apply(vertices).numpy()
        _assert_renders_like_ray_casting(out, moved)
    assert builds == [True, False, False]


@pytest.mark.parametrize("field", ["mask", "weighted_depth"])
def test_gradients_through_a_frame_match_finite_differences(field):
    """Silhouette and interior derivatives reach the frame's translation when the mesh
    is rendered through it (the BVH holding the unposed mesh): AD vs central FD of a
    1024-spp render of the posed mesh."""
    from catpose.geometry import Similarity

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    vertices = torch.tensor(sphere.vertices, dtype=torch.float64)
    faces = torch.tensor(sphere.faces)
    rotation = axis_angle_to_matrix(torch.tensor([0.2, 0.3, 0.1], dtype=torch.float64))
    base = torch.tensor([0.02, 0.01, 0.9], dtype=torch.float64)
    scale = torch.tensor(0.12, dtype=torch.float64)

    def loss(renderer, shift, seed):
        frame = Similarity(scale, rotation, base + shift)
        if renderer.boundary:  # the renderer under test: through the frame
            out = renderer.render(vertices, faces, seed=seed, frame=frame)
        else:  # the finite-difference reference: the posed mesh
            out = renderer.render(frame.apply(vertices), faces, seed=seed)
        return (getattr(out, field).double() * _smooth_weights()).sum()

    renderer = MitsubaDepthRenderer(CAMERA, spp=16, silhouette_spp=64)
    ad = _ad_gradient(renderer, loss)
    fd = _fd_gradient(loss)
    for axis in range(3):
        assert abs(float(ad[axis] - fd[axis])) < 0.05 * abs(float(fd[axis])), (axis, ad, fd)


def test_render_through_a_stretched_frame_matches_ray_casting_the_stretched_mesh(monkeypatch):
    """An :class:`~catpose.geometry.Affine` frame (a pose with a stretch along the
    object's axes) draws the mesh stretched and posed (trimesh ray casting of the
    explicitly moved mesh is the oracle), still without rebuilding the BVH."""
    from catpose.geometry import Affine

    box, vertices, faces = _offset_box()
    renderer = MitsubaDepthRenderer(CAMERA, spp=64)
    builds = _count_rebuilds(monkeypatch)
    pose = _frame([0.4, 0.7, 0.2], [0.05, -0.03, 1.0], 0.25)
    for stretch in ([1.0, 1.0, 1.0], [1.4, 0.8, 1.0], [0.7, 1.3, 1.2]):
        frame = Affine.stretched(pose, torch.tensor(stretch, dtype=torch.float64))
        out = renderer.render(vertices, faces, seed=0, frame=frame)
        moved = box.copy()  # s R (k * p) + t in NumPy
        moved.vertices = (
            0.25 * (box.vertices * np.array(stretch)) @ pose.rotation.numpy().T
            + pose.translation.numpy()
        )
        _assert_renders_like_ray_casting(out, moved)
    assert builds == [True, False, False]


@pytest.mark.parametrize("field", ["mask", "weighted_depth"])
def test_gradients_through_a_stretched_frame_match_finite_differences(field):
    """Silhouette and interior derivatives reach the stretch factors of an Affine frame:
    AD through the frame vs central FD of a 1024-spp render of the stretched, posed
    mesh."""
    from catpose.geometry import Affine, Similarity

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    vertices = torch.tensor(sphere.vertices, dtype=torch.float64)
    faces = torch.tensor(sphere.faces)
    rotation = axis_angle_to_matrix(torch.tensor([0.2, 0.3, 0.1], dtype=torch.float64))
    pose = Similarity(
        torch.tensor(0.12, dtype=torch.float64),
        rotation,
        torch.tensor([0.02, 0.01, 0.9], dtype=torch.float64),
    )
    base = torch.tensor([1.2, 0.8, 1.0], dtype=torch.float64)

    def loss(renderer, shift, seed):
        frame = Affine.stretched(pose, base + 4 * shift)
        if renderer.boundary:  # the renderer under test: through the frame
            out = renderer.render(vertices, faces, seed=seed, frame=frame)
        else:  # the finite-difference reference: the stretched, posed mesh
            out = renderer.render(frame.apply(vertices), faces, seed=seed)
        return (getattr(out, field).double() * _smooth_weights()).sum()

    renderer = MitsubaDepthRenderer(CAMERA, spp=16, silhouette_spp=64)
    ad = _ad_gradient(renderer, loss)
    fd = _fd_gradient(loss)
    scale = float(fd.abs().max())
    for axis in range(3):
        assert abs(float(ad[axis] - fd[axis])) < 0.05 * scale, (axis, ad, fd)


def test_render_frame_must_be_one_similarity():
    renderer = MitsubaDepthRenderer(CAMERA, spp=1)
    with pytest.raises(InputError, match="frame"):
        renderer.render(QUAD, QUAD_FACES, frame="not a pose")
