"""Mitsuba ray-cast depth against trimesh's own ray-triangle intersector."""

import numpy as np
import pytest
import torch
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from catpose.errors import InputError
from catpose.geometry import Intrinsics
from catpose.render import pixel_ray_directions, raycast_depth

# Unequal focal lengths and an off-centre principal point on purpose.
CAMERA = Intrinsics(fx=110.0, fy=90.0, cx=30.3, cy=21.7, width=64, height=48)


@pytest.fixture(scope="module")
def posed_mesh():
    mesh = trimesh.creation.box(extents=[0.3, 0.2, 0.25])
    mesh = trimesh.util.concatenate([mesh, trimesh.creation.icosphere(2, radius=0.12)])
    mesh.apply_transform(trimesh.transformations.euler_matrix(0.4, 0.7, 0.2))
    mesh.apply_translation([0.05, -0.03, 1.0])
    return mesh


def _trimesh_depth(mesh, intrinsics):
    # Rays through pixel centres (u, v) -> ((u - cx) / fx, (v - cy) / fy, 1), built here
    # independently of catpose.
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width]
    dirs = np.stack(
        [
            (u - intrinsics.cx) / intrinsics.fx,
            (v - intrinsics.cy) / intrinsics.fy,
            np.ones(u.shape),
        ],
        -1,
    ).reshape(-1, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.zeros_like(dirs)
    locations, ray_index, tri_index = RayMeshIntersector(mesh).intersects_location(
        origins, dirs, multiple_hits=False
    )
    depth = np.zeros(len(dirs))
    face = np.full(len(dirs), -1)
    depth[ray_index] = locations[:, 2]
    face[ray_index] = tri_index
    return depth.reshape(intrinsics.height, intrinsics.width), face.reshape(
        intrinsics.height, intrinsics.width
    )


def test_depth_and_faces_match_trimesh_ray_casting(posed_mesh):
    result = raycast_depth(
        torch.tensor(posed_mesh.vertices, dtype=torch.float32),
        torch.tensor(posed_mesh.faces),
        CAMERA,
    )
    expected, expected_face = _trimesh_depth(posed_mesh, CAMERA)
    ours = result.depth.numpy()
    both = (ours > 0) & (expected > 0)
    assert both.sum() > 500
    assert np.abs(ours[both] - expected[both]).max() < 1e-4
    assert ((ours > 0) != (expected > 0)).sum() <= 2  # grazing rays at the silhouette at most
    assert (result.face_index.numpy()[both] == expected_face[both]).mean() > 0.99
    np.testing.assert_array_equal(result.coverage.numpy(), (ours > 0).astype(np.float32))


def test_pixel_centre_convention_on_a_hand_worked_quad():
    # A quad at z = 2 covering x in [0, 1]: with fx = 10 and cx = 4.5, the ray through
    # column u hits x = (u - 4.5) * 2 / 10, so columns 5..9 are covered (x = 0.1 .. 0.9)
    # and column 4 (x = -0.1) is not.
    camera = Intrinsics(10.0, 10.0, 4.5, 2.0, 10, 5)
    vertices = torch.tensor([[0.0, -5, 2], [1.0, -5, 2], [1.0, 5, 2], [0.0, 5, 2]])
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    result = raycast_depth(vertices, faces, camera)
    covered_columns = np.flatnonzero(result.depth.numpy()[2] > 0)
    assert covered_columns.tolist() == [5, 6, 7, 8, 9]
    np.testing.assert_allclose(result.depth.numpy()[:, 5:], 2.0, atol=1e-6)


def test_supersampled_coverage_is_the_covered_fraction_of_a_pixel():
    # Edge at x = 0 through the middle of column 5 (u = 5 maps to x = 0 when cx = 5).
    camera = Intrinsics(10.0, 10.0, 5.0, 2.0, 10, 5)
    vertices = torch.tensor([[0.0, -5, 2], [1.0, -5, 2], [1.0, 5, 2], [0.0, 5, 2]])
    faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
    result = raycast_depth(vertices, faces, camera, samples_per_axis=4)
    np.testing.assert_allclose(result.coverage.numpy()[:, 5], 0.5)
    np.testing.assert_allclose(result.coverage.numpy()[:, 6], 1.0)
    np.testing.assert_allclose(result.coverage.numpy()[:, 4], 0.0)


def test_mesh_behind_the_camera_gives_an_empty_render(posed_mesh):
    behind = torch.tensor(posed_mesh.vertices * [1, 1, -1], dtype=torch.float32)
    result = raycast_depth(behind, torch.tensor(posed_mesh.faces), CAMERA)
    assert float(result.depth.abs().sum()) == 0.0 and int((result.face_index >= 0).sum()) == 0


def test_bad_meshes_raise():
    faces = torch.tensor([[0, 1, 2]])
    with pytest.raises(InputError, match="NaN"):
        raycast_depth(torch.full((3, 3), float("nan")), faces, CAMERA)
    with pytest.raises(InputError, match="out of range"):
        raycast_depth(torch.zeros(3, 3), torch.tensor([[0, 1, 5]]), CAMERA)
    with pytest.raises(InputError, match="empty"):
        raycast_depth(torch.zeros(3, 3), torch.zeros((0, 3), dtype=torch.int64), CAMERA)


def test_pixel_ray_directions_sub_samples_are_centred_in_the_pixel():
    dirs = pixel_ray_directions(CAMERA, samples_per_axis=2)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    # Projecting the sub-sample rays back to the image gives pixel centre +- 1/4 pixel.
    u = CAMERA.fx * dirs[..., 0] / dirs[..., 2] + CAMERA.cx
    v = CAMERA.fy * dirs[..., 1] / dirs[..., 2] + CAMERA.cy
    np.testing.assert_allclose(u[:, 3, 7], [6.75, 7.25, 6.75, 7.25])
    np.testing.assert_allclose(v[:, 3, 7], [2.75, 2.75, 3.25, 3.25])
