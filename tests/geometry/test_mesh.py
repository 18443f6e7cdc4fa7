"""Mesh operations against trimesh and scipy."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.interpolate import RegularGridInterpolator

from catpose.errors import InputError
from catpose.geometry import (
    TriangleMesh,
    box_cage_deform,
    face_adjacency,
    face_areas,
    face_normals,
    laplacian_loss,
    normal_consistency_loss,
    normalize_to_unit_diagonal,
    sample_surface,
    sample_surface_with_faces,
    uniform_laplacian,
    vertex_normals,
)


@pytest.fixture(scope="module")
def bumpy():
    """An icosphere with a seeded radial bump: irregular triangles, closed and oriented."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(0)
    vertices = sphere.vertices * rng.uniform(0.8, 1.2, (len(sphere.vertices), 1))
    return trimesh.Trimesh(vertices, sphere.faces, process=False)


def _tensors(tm, dtype=torch.float64):
    return torch.tensor(tm.vertices, dtype=dtype), torch.tensor(tm.faces, dtype=torch.int64)


def test_normals_and_areas_match_trimesh(bumpy):
    v, f = _tensors(bumpy)
    np.testing.assert_allclose(face_areas(v, f).numpy(), bumpy.area_faces, atol=1e-12)
    np.testing.assert_allclose(face_normals(v, f).numpy(), bumpy.face_normals, atol=1e-10)
    # Outward: normals point away from the centre on a star-shaped mesh.
    centroids = bumpy.triangles_center
    assert ((face_normals(v, f).numpy() * centroids).sum(1) > 0).all()
    # Area-weighted vertex normals, computed independently from trimesh's face data.
    expected = np.zeros_like(bumpy.vertices)
    for corner in range(3):
        np.add.at(expected, bumpy.faces[:, corner], bumpy.face_normals * bumpy.area_faces[:, None])
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(vertex_normals(v, f).numpy(), expected, atol=1e-10)


def test_batched_vertices_share_faces(bumpy):
    v, f = _tensors(bumpy)
    batch = torch.stack([v, 2 * v])
    np.testing.assert_allclose(face_areas(batch, f)[1].numpy(), 4 * bumpy.area_faces, atol=1e-10)


def test_surface_samples_follow_face_areas_and_lie_on_faces(bumpy):
    v, f = _tensors(bumpy)
    n = 200_000
    samples = sample_surface_with_faces(v, f, n, torch.Generator().manual_seed(0))
    counts = np.bincount(samples.face_indices.numpy(), minlength=len(f))
    expected = n * bumpy.area_faces / bumpy.area
    chi2 = ((counts - expected) ** 2 / expected).sum()
    dof = len(f) - 1
    assert chi2 < dof + 5 * np.sqrt(2 * dof)  # ~5 sigma of the chi-square distribution
    _, distance, _ = trimesh.proximity.closest_point(bumpy, samples.points[:2000].numpy())
    assert distance.max() < 1e-9
    # Uniform inside a triangle: the mean of the barycentrics is (1/3, 1/3, 1/3).
    np.testing.assert_allclose(samples.barycentrics.mean(0).numpy(), [1 / 3] * 3, atol=5e-3)


def test_surface_sampling_is_seeded_and_differentiable(bumpy):
    v, f = _tensors(bumpy)
    a = sample_surface(v, f, 64, torch.Generator().manual_seed(3))
    b = sample_surface(v, f, 64, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    leaf = v.clone().requires_grad_()
    assert torch.autograd.gradcheck(
        lambda x: sample_surface(x, f, 32, torch.Generator().manual_seed(1)), (leaf,)
    )


def test_uniform_laplacian_matches_trimesh(bumpy):
    v, f = _tensors(bumpy)
    ours = uniform_laplacian(f, len(v), torch.float64).to_dense().numpy()
    averaging = trimesh.smoothing.laplacian_calculation(bumpy, equal_weight=True).toarray()
    np.testing.assert_allclose(ours, np.eye(len(v)) - averaging, atol=1e-12)


def test_laplacian_loss_is_zero_for_translation_and_matches_dense_formula(bumpy):
    v, f = _tensors(bumpy)
    assert float(laplacian_loss(v, v + torch.tensor([1.0, 2.0, 3.0], dtype=v.dtype), f)) < 1e-24
    gen = torch.Generator().manual_seed(2)
    deformed = v + 0.05 * torch.randn(v.shape, generator=gen, dtype=v.dtype)
    averaging = trimesh.smoothing.laplacian_calculation(bumpy, equal_weight=True).toarray()
    lap = np.eye(len(v)) - averaging
    delta = lap @ deformed.numpy() - lap @ v.numpy()
    expected = (delta**2).sum(1).mean()
    assert float(laplacian_loss(v, deformed, f)) == pytest.approx(expected, rel=1e-10)
    batch = laplacian_loss(v, torch.stack([v, deformed]), f)
    assert batch.shape == (2,) and float(batch[1]) == pytest.approx(expected, rel=1e-10)


def test_normal_consistency_matches_trimesh_adjacency_angles(bumpy):
    v, f = _tensors(bumpy)
    pairs = face_adjacency(f, len(v)).numpy()
    expected_pairs = np.sort(bumpy.face_adjacency, axis=1)
    assert {tuple(p) for p in pairs} == {tuple(p) for p in expected_pairs}
    expected = (1 - np.cos(bumpy.face_adjacency_angles)).mean()
    assert float(normal_consistency_loss(v, f)) == pytest.approx(expected, rel=1e-9)
    flat = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float64)
    quad = torch.tensor([[0, 1, 2], [0, 2, 3]])
    assert float(normal_consistency_loss(flat, quad)) == pytest.approx(0.0, abs=1e-15)
    # Folding the quad 90 degrees about its diagonal: 1 - cos(90 deg) = 1.
    folded = flat.clone()
    folded[3] = torch.tensor([0.5, 0.5, np.sqrt(0.5)], dtype=torch.float64)
    assert float(normal_consistency_loss(folded, quad)) == pytest.approx(1.0, abs=1e-12)


def test_non_manifold_edge_gives_all_face_pairs():
    faces = torch.tensor([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert {tuple(p) for p in face_adjacency(faces, 5).tolist()} == {(0, 1), (0, 2), (1, 2)}


def test_box_cage_matches_scipy_trilinear_interpolation(bumpy):
    v, _ = _tensors(bumpy)
    gen = torch.Generator().manual_seed(4)
    offsets = 0.2 * torch.randn((2, 2, 2, 3), generator=gen, dtype=torch.float64)
    deformed = box_cage_deform(v, cage_offsets=offsets)
    lo, hi = v.min(0).values.numpy(), v.max(0).values.numpy()
    grid = tuple(np.array([lo[i], hi[i]]) for i in range(3))
    expected = v.numpy() + np.stack(
        [RegularGridInterpolator(grid, offsets[..., c].numpy())(v.numpy()) for c in range(3)], 1
    )
    np.testing.assert_allclose(deformed.numpy(), expected, atol=1e-12)
    assert torch.equal(box_cage_deform(v, cage_offsets=torch.zeros_like(offsets)), v)
    random_a = box_cage_deform(v, 0.1, torch.Generator().manual_seed(1))
    random_b = box_cage_deform(v, 0.1, torch.Generator().manual_seed(1))
    assert torch.equal(random_a, random_b)
    bound = 0.1 * (v.max(0).values - v.min(0).values)
    assert ((random_a - v).abs() <= bound + 1e-12).all()


def test_normalize_and_container_round_trip_through_trimesh(bumpy):
    v, f = _tensors(bumpy)
    normalised, centre, diagonal = normalize_to_unit_diagonal(v * 3 + 1)
    lo, hi = normalised.min(0).values, normalised.max(0).values
    assert float((hi - lo).norm()) == pytest.approx(1.0)
    np.testing.assert_allclose(((lo + hi) / 2).numpy(), 0, atol=1e-12)
    mesh = TriangleMesh(v, f)
    back = TriangleMesh.from_trimesh(mesh.to_trimesh(), dtype=torch.float64)
    assert torch.equal(back.vertices, v) and torch.equal(back.faces, f)


def test_bad_meshes_are_rejected():
    with pytest.raises(InputError, match="out of range"):
        TriangleMesh(torch.zeros(3, 3), torch.tensor([[0, 1, 3]]))
    with pytest.raises(InputError, match="NaN"):
        TriangleMesh(torch.full((3, 3), float("nan")), torch.tensor([[0, 1, 2]]))
    with pytest.raises(InputError, match="integer"):
        TriangleMesh(torch.zeros(3, 3), torch.tensor([[0.0, 1.0, 2.0]]))
    with pytest.raises(InputError, match="zero total area"):
        sample_surface(torch.zeros(3, 3), torch.tensor([[0, 1, 2]]), 10)


def test_edge_neighbours_match_trimesh_face_adjacency(bumpy):
    from catpose.geometry import edge_neighbours

    faces = torch.tensor(bumpy.faces)
    across = edge_neighbours(faces).numpy()
    expected = {tuple(sorted(p)) for p in bumpy.face_adjacency.tolist()}
    ours = {tuple(sorted((f, int(n)))) for f in range(len(faces)) for n in across[f] if n >= 0}
    assert ours == expected
    # Edge k of a face is the one opposite vertex k: the neighbour shares the other two.
    for f in range(0, len(faces), 37):
        for k in range(3):
            shared = set(bumpy.faces[f]) - {bumpy.faces[f][k]}
            assert shared <= set(bumpy.faces[across[f, k]])
    open_quad = torch.tensor([[0, 1, 2], [0, 2, 3]])
    assert edge_neighbours(open_quad).tolist() == [[-1, 1, -1], [-1, -1, 0]]
