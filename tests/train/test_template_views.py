"""Template views: ray-cast points checked against trimesh, the pose prior's geometry,
and the contrastive correspondence loss against a brute-force evaluation."""

import math

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from catpose.errors import InputError
from catpose.geometry import Intrinsics
from catpose.losses import correspondence_contrastive_loss
from catpose.shapes import template
from catpose.train.template_views import (
    TemplateViewConfig,
    render_template_view,
    sample_view_pose,
    visible_points,
    visible_points_posed,
)

CAMERA = Intrinsics.parse("150.0,148.0,63.3,47.6,128,96")


def test_visible_points_are_the_first_hits_trimesh_finds():
    mesh = template("mug")
    posed = mesh.vertices.double() * 0.2 + torch.tensor([0.02, -0.01, 0.6], dtype=torch.float64)
    pixels, points = visible_points(posed, mesh.faces, CAMERA)
    assert pixels.shape[0] > 200
    # oracle: trimesh's ray casting through the same pixel centres
    directions = np.stack(
        [
            (pixels[:, 0].numpy() - CAMERA.cx) / CAMERA.fx,
            (pixels[:, 1].numpy() - CAMERA.cy) / CAMERA.fy,
            np.ones(pixels.shape[0]),
        ],
        axis=1,
    )
    scene = trimesh.Trimesh(posed.numpy(), mesh.faces.numpy(), process=False)
    hits, ray_index, _ = RayMeshIntersector(scene).intersects_location(
        np.zeros_like(directions), directions, multiple_hits=True
    )
    first = np.full(len(directions), np.inf)
    np.minimum.at(first, ray_index, hits[:, 2])
    covered = np.isfinite(first)
    assert covered.mean() > 0.98  # silhouette-grazing rays may differ between the two
    error = np.abs(points[:, 2].numpy()[covered] - first[covered])
    assert np.median(error) < 1e-5 and np.percentile(error, 95) < 1e-3
    # and no pixel of the bounding box that trimesh hits is missing
    u, v = np.meshgrid(np.arange(CAMERA.width), np.arange(CAMERA.height))
    all_dirs = np.stack(
        [(u.ravel() - CAMERA.cx) / CAMERA.fx, (v.ravel() - CAMERA.cy) / CAMERA.fy,
         np.ones(u.size)], axis=1,
    )  # fmt: skip
    any_hit = RayMeshIntersector(scene).intersects_any(np.zeros_like(all_dirs), all_dirs)
    assert abs(int(any_hit.sum()) - pixels.shape[0]) <= 0.02 * pixels.shape[0]


def test_posed_casting_in_the_object_frame_sees_what_casting_the_posed_mesh_sees():
    """The kept-loaded path (rays mapped into the object frame by the inverse pose, one
    BVH per mesh) must give the pixels and points of ray casting the posed mesh."""
    from catpose.geometry import Similarity, axis_angle_to_matrix

    mesh = template("camera")
    for i in range(4):
        rotation = axis_angle_to_matrix(
            torch.tensor([math.pi + 0.4 * i, 0.3 + 0.5 * i, 0.1], dtype=torch.float64)
        )
        pose = Similarity(
            torch.tensor(0.12 + 0.03 * i, dtype=torch.float64),
            rotation,
            torch.tensor([0.03 * i - 0.04, 0.01, 0.45 + 0.1 * i], dtype=torch.float64),
        )
        pixels, points = visible_points(pose.apply(mesh.vertices.double()), mesh.faces, CAMERA)
        got_pixels, got_points = visible_points_posed(
            mesh.vertices, mesh.faces, pose, CAMERA, "test-camera"
        )
        assert pixels.shape[0] > 100
        assert torch.equal(got_pixels, pixels)
        error = (got_points - points).norm(dim=1)
        assert float(error.median()) < 1e-6 and float(error.max()) < 1e-4
    # the same key with other vertices reloads the mesh instead of reusing the old one
    bigger = mesh.vertices * 1.3
    pose = Similarity(torch.tensor(0.15, dtype=torch.float64), rotation, pose.translation)
    expected, _ = visible_points(pose.apply(bigger.double()), mesh.faces, CAMERA)
    got, _ = visible_points_posed(bigger, mesh.faces, pose, CAMERA, "test-camera")
    assert torch.equal(got, expected)


def test_view_pose_is_upright_under_the_sampled_elevation():
    config = TemplateViewConfig(elevation_deg=[30.0, 30.0], roll_deg=0.0)
    observed = torch.randn(200, 3, dtype=torch.float64) * 0.02 + torch.tensor([0.1, 0.0, 0.8])
    generator = torch.Generator().manual_seed(3)
    for _ in range(5):
        pose = sample_view_pose(observed, config, generator)
        up = pose.rotation @ torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        e = math.radians(30.0)
        # object up is world up: camera (0, -cos e, -sin e) for a camera looking down by e
        assert torch.allclose(up, torch.tensor([0.0, -math.cos(e), -math.sin(e)]).double())
        assert torch.linalg.det(pose.rotation) == pytest.approx(1.0)
        # placed at (slightly behind) the observation, at its scale
        assert (
            torch.linalg.norm(
                pose.translation[:2] / pose.translation[2] - torch.tensor([0.125, 0.0]).double()
            )
            < 0.02
        )
        diagonal = float((observed.amax(0) - observed.amin(0)).norm())
        assert diagonal <= float(pose.scale) <= 1.4 * diagonal + 1e-9


def test_rendered_view_points_lie_on_the_template_where_the_pose_puts_them():
    mesh = template("laptop")
    config = TemplateViewConfig(depth_noise=0.0, occlusion=0.0)
    observed = torch.randn(300, 3) * 0.05 + torch.tensor([0.0, 0.0, 0.7])
    view = render_template_view(
        mesh.vertices.float(), mesh.faces, observed, CAMERA, 256, config,
        torch.Generator().manual_seed(0),
    )  # fmt: skip
    assert view is not None and view.points.shape == (256, 3)
    _, distance, _ = trimesh.proximity.closest_point(
        mesh.to_trimesh(), view.object_points.double().numpy()
    )
    assert distance.max() < 1e-5
    assert torch.allclose(
        view.pose.apply(view.object_points.double()).float(), view.points, atol=1e-5
    )
    # with noise the points move along their rays only
    noisy = render_template_view(
        mesh.vertices.float(), mesh.faces, observed, CAMERA, 256, TemplateViewConfig(occlusion=0.0),
        torch.Generator().manual_seed(0),
    )  # fmt: skip
    rays = noisy.pose.apply(noisy.object_points.double())
    cosine = torch.nn.functional.cosine_similarity(rays, noisy.points.double(), dim=1)
    assert cosine.min() > 1 - 1e-9 and (rays - noisy.points).norm(dim=1).max() > 1e-4


def test_a_template_out_of_view_gives_none():
    mesh = template("can")
    behind = torch.tensor([[0.0, 0.0, -0.5], [0.01, 0.0, -0.5], [0.0, 0.01, -0.52]])
    assert (
        render_template_view(mesh.vertices.float(), mesh.faces, behind, CAMERA, 64,
                             TemplateViewConfig(), torch.Generator().manual_seed(0))
        is None
    )  # fmt: skip


def _brute_force_contrastive(fm, fo, pm, po, radius, temperature):
    """The loss written out with loops over queries."""
    m, n = pm.shape[0], po.shape[0]
    logits = (fm @ fo.T) / temperature
    d = torch.cdist(pm, po)
    to_mesh = []
    for j in range(n):
        positives = [i for i in range(m) if d[i, j] <= radius or d[i, j] == d[:, j].min()]
        to_mesh.append(-math.log(sum(math.exp(logits[i, j]) for i in positives)
                                 / sum(math.exp(logits[i, j]) for i in range(m))))  # fmt: skip
    to_observed = []
    for i in range(m):
        positives = [j for j in range(n) if d[i, j] <= radius]
        if positives:
            to_observed.append(-math.log(sum(math.exp(logits[i, j]) for j in positives)
                                         / sum(math.exp(logits[i, j]) for j in range(n))))  # fmt: skip
    return 0.5 * (np.mean(to_mesh) + np.mean(to_observed))


def test_contrastive_loss_matches_a_brute_force_evaluation():
    generator = torch.Generator().manual_seed(0)
    pm = torch.rand(12, 3, generator=generator, dtype=torch.float64)
    po = pm[:7] + 0.01 * torch.randn(7, 3, generator=generator, dtype=torch.float64)
    fm = torch.nn.functional.normalize(torch.randn(12, 5, generator=generator).double(), dim=1)
    fo = torch.nn.functional.normalize(torch.randn(7, 5, generator=generator).double(), dim=1)
    loss = correspondence_contrastive_loss(fm[None], fo[None], pm[None], po[None], 0.2, 0.1)
    assert float(loss[0]) == pytest.approx(
        _brute_force_contrastive(fm, fo, pm, po, 0.2, 0.1), rel=1e-9
    )
    # the features of the true correspondences score lower than shuffled ones
    aligned = correspondence_contrastive_loss(fm[None], fm[None, :7], pm[None], po[None], 0.02, 0.1)
    shuffled = correspondence_contrastive_loss(
        fm[None], fm[None, torch.randperm(7, generator=generator)], pm[None], po[None], 0.02, 0.1
    )
    assert float(aligned) < float(shuffled)
    with pytest.raises(InputError):
        correspondence_contrastive_loss(fm[None], fo[None], pm[None], po[None], 0.0, 0.1)


def test_contrastive_loss_has_finite_gradients_where_mesh_points_are_unseen():
    pm = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]], dtype=torch.float64)
    po = pm[:1].clone()  # mesh points 1 and 2 are not seen
    fm = torch.nn.functional.normalize(torch.randn(3, 4, dtype=torch.float64), dim=1)
    fm.requires_grad_(True)
    fo = torch.nn.functional.normalize(torch.randn(1, 4, dtype=torch.float64), dim=1)
    loss = correspondence_contrastive_loss(fm[None], fo[None], pm[None], po[None], 0.1, 0.1)
    loss.sum().backward()
    assert torch.isfinite(fm.grad).all() and fm.grad[0].abs().sum() > 0


def test_symmetric_views_face_the_camera_so_correspondences_are_unique():
    config = TemplateViewConfig()
    observed = torch.randn(200, 3, dtype=torch.float64) * 0.02 + torch.tensor([-0.15, 0.05, 0.7])
    generator = torch.Generator().manual_seed(5)
    for _ in range(5):
        pose = sample_view_pose(observed, config, generator, symmetric=True)
        r = pose.rotation
        assert torch.allclose(r.T @ r, torch.eye(3, dtype=torch.float64), atol=1e-9)
        assert torch.linalg.det(r) == pytest.approx(1.0)
        # object +z, the object's front, lies in the plane of its axis and the camera
        to_camera = -pose.translation / pose.translation.norm()
        normal = torch.linalg.cross(r[:, 1], to_camera)
        assert abs(float(r[:, 2] @ normal)) < 1e-9 and float(r[:, 2] @ to_camera) > 0
