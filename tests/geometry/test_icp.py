"""ICP on a partial view: recovers a known perturbation (the oracle is the perturbation)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from catpose.errors import InputError
from catpose.geometry import (
    Similarity,
    axis_angle_to_matrix,
    geodesic_angle,
    icp,
    icp_detailed,
    sample_surface,
)


def _shape():
    """A closed asymmetric box-with-bump shape (no symmetry ICP could slide along)."""
    box = trimesh.creation.box(extents=[0.12, 0.08, 0.05])
    bump = trimesh.creation.icosphere(2, radius=0.03)
    bump.apply_translation([0.04, 0.04, 0.0])
    mesh = trimesh.util.concatenate([box, bump])
    return torch.tensor(mesh.vertices, dtype=torch.float64), torch.tensor(mesh.faces)


@pytest.fixture(scope="module")
def model_points():
    v, f = _shape()
    return sample_surface(v, f, 2000, torch.Generator().manual_seed(0))


def _perturbation():
    axis = torch.tensor([1.0, 2.0, -1.0], dtype=torch.float64)
    axis = axis / axis.norm()
    rotation = axis_angle_to_matrix(axis * math.radians(15))
    return Similarity(
        torch.tensor(1.1, dtype=torch.float64),
        rotation,
        torch.tensor([0.03, 0.0, 0.0], dtype=torch.float64),
    )


def test_icp_recovers_15deg_3cm_10pct_scale_from_a_partial_view(model_points):
    truth = _perturbation()
    # The observation: an independent sampling of the surface, perturbed, with 0.5 mm
    # noise, and only the half nearer a camera looking along +z (a partial view).
    v, f = _shape()
    independent = sample_surface(v, f, 3000, torch.Generator().manual_seed(1))
    observed = truth.apply(independent)
    observed = observed + 0.0005 * torch.randn(
        observed.shape, generator=torch.Generator().manual_seed(2), dtype=observed.dtype
    )
    partial = observed[observed[:, 2] < observed[:, 2].median()]
    result = icp_detailed(
        model_points, partial, estimate_scale=True, max_iterations=300, tolerance=1e-9
    )
    est = result.similarity
    angle = math.degrees(float(geodesic_angle(est.rotation, truth.rotation)))
    assert angle < 1.0
    assert float((est.translation - truth.translation).norm()) < 0.002
    assert abs(float(est.scale) - 1.1) < 0.01
    assert result.converged and result.rmse < 0.004  # ~ the 2000-point sampling spacing


def test_rigid_icp_keeps_unit_scale_and_refines_a_close_start(model_points):
    rotation = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.radians(8)], dtype=torch.float64))
    truth = Similarity(
        torch.tensor(1.0, dtype=torch.float64),
        rotation,
        torch.tensor([0.01, -0.01, 0.02], dtype=torch.float64),
    )
    observed = truth.apply(model_points)
    est = icp(
        model_points,
        observed,
        direction="symmetric",
        overlap=1.0,
        max_iterations=100,
        tolerance=1e-10,
    )
    assert float(est.scale) == 1.0
    np.testing.assert_allclose(est.matrix().numpy(), truth.matrix().numpy(), atol=1e-4)


def test_icp_bad_input():
    with pytest.raises(InputError, match="at least 3"):
        icp(torch.randn(2, 3), torch.randn(10, 3))
    with pytest.raises(InputError, match="overlap"):
        icp(torch.randn(10, 3), torch.randn(10, 3), overlap=0.0)
    with pytest.raises(InputError, match="max_distance"):
        icp(torch.randn(10, 3), torch.randn(10, 3) + 100.0, max_distance=0.01)


def test_icp_with_its_defaults_converges_from_12deg_3cm_on_a_partial_view(model_points):
    """The iteration cap must not end a slowly converging scaled ICP: with its defaults
    it reaches the perturbation (the oracle) and says it converged."""
    axis = torch.tensor([0.3, 1.0, 0.2], dtype=torch.float64)
    truth = Similarity(
        torch.tensor(0.9, dtype=torch.float64),
        axis_angle_to_matrix(axis / axis.norm() * math.radians(12)),
        torch.tensor([0.0, 0.03, 0.0], dtype=torch.float64),
    )
    v, f = _shape()
    observed = truth.apply(sample_surface(v, f, 3000, torch.Generator().manual_seed(3)))
    partial = observed[observed[:, 2] < observed[:, 2].median()]
    result = icp_detailed(model_points, partial, estimate_scale=True)
    angle = math.degrees(float(geodesic_angle(result.similarity.rotation, truth.rotation)))
    assert result.converged
    assert angle < 1.0
    assert float((result.similarity.translation - truth.translation).norm()) < 0.002


@pytest.mark.parametrize("direction", ["dst_to_src", "src_to_dst", "symmetric"])
@pytest.mark.parametrize("about_axis", [False, True])
def test_one_icp_iteration_is_brute_force_matching_then_umeyama(direction, about_axis):
    """One iteration from a given start = nearest neighbours by brute force (all pairwise
    distances), the closest 90 % of the pairs kept, refitted by ``umeyama`` (itself
    checked against its closed forms): the oracle shares no code with ICP's loop."""
    from scipy.spatial.distance import cdist

    from catpose.geometry import umeyama

    g = torch.Generator().manual_seed(5)
    src = torch.randn(300, 3, generator=g, dtype=torch.float64) * torch.tensor([0.1, 0.05, 0.03])
    dst = torch.randn(200, 3, generator=g, dtype=torch.float64) * 0.06 + 0.01
    axis = torch.tensor([0.2, 1.0, -0.1], dtype=torch.float64) if about_axis else None
    start = Similarity(
        torch.tensor(0.8, dtype=torch.float64),
        axis_angle_to_matrix(torch.tensor([0.0, 0.4, 0.0], dtype=torch.float64)),
        torch.tensor([0.01, -0.02, 0.005], dtype=torch.float64),
    )
    result = icp_detailed(
        src, dst, start, estimate_scale=True, max_iterations=1, direction=direction, axis=axis
    )
    moved = start.apply(src).numpy()
    pairs_src, pairs_dst, dist = [], [], []
    if direction in ("dst_to_src", "symmetric"):
        d = cdist(dst.numpy(), moved, "sqeuclidean")
        pairs_src.append(src[d.argmin(1)])
        pairs_dst.append(dst)
        dist.append(d.min(1))
    if direction in ("src_to_dst", "symmetric"):
        d = cdist(moved, dst.numpy(), "sqeuclidean")
        pairs_src.append(src)
        pairs_dst.append(dst[d.argmin(1)])
        dist.append(d.min(1))
    dist = np.concatenate(dist)
    keep = torch.from_numpy(np.argsort(dist)[: int(round(0.9 * len(dist)))])
    expected = umeyama(torch.cat(pairs_src)[keep], torch.cat(pairs_dst)[keep], axis=axis)
    torch.testing.assert_close(result.similarity.matrix(), expected.matrix(), atol=1e-9, rtol=0)
    assert result.rmse == pytest.approx(float(np.sort(dist)[: len(keep)].mean()) ** 0.5)


def test_icp_about_an_axis_recovers_a_turn_and_only_turns_about_it(model_points):
    """A 20 deg turn about a tilted axis, 2 cm shift and 5 % scale, recovered by ICP
    restricted to that axis; its rotation stays a rotation about the axis."""
    axis = torch.tensor([0.1, 1.0, 0.3], dtype=torch.float64)
    axis = axis / axis.norm()
    truth = Similarity(
        torch.tensor(1.05, dtype=torch.float64),
        axis_angle_to_matrix(axis * math.radians(20)),
        torch.tensor([0.02, 0.0, -0.01], dtype=torch.float64),
    )
    v, f = _shape()
    observed = truth.apply(sample_surface(v, f, 3000, torch.Generator().manual_seed(4)))
    partial = observed[observed[:, 2] < observed[:, 2].median()]
    result = icp_detailed(model_points, partial, estimate_scale=True, axis=axis)
    rotation = result.similarity.rotation
    assert math.degrees(float(geodesic_angle(rotation, truth.rotation))) < 0.5
    torch.testing.assert_close(rotation @ axis, axis, atol=1e-12, rtol=0)
    assert float((result.similarity.translation - truth.translation).norm()) < 0.002


def test_icp_rejects_a_batch_of_axes_and_reports_a_degenerate_fit():
    """Several axes are not one direction; a source of coinciding points has no scale
    (the fit would be NaN): both are named errors, not NaN poses or index errors."""
    from catpose.errors import DegenerateInputError

    points = torch.randn(20, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    with pytest.raises(InputError, match="axis"):
        icp(points, points, axis=torch.ones(2, 3, dtype=torch.float64))
    with pytest.raises(DegenerateInputError, match="degenerated"):
        icp(torch.zeros(5, 3, dtype=torch.float64), points, estimate_scale=True)


def test_icp_queries_its_neighbours_on_one_thread_and_restores_torchs_count(
    model_points, monkeypatch
):
    """pykdtree's queries run on torch's OpenMP pool: ICP runs them single-threaded (two
    threads contended with Dr.Jit's workers in the pipeline) and leaves torch's thread
    count as it was; the neighbours are scipy's cKDTree's (exact)."""
    import importlib

    from scipy.spatial import cKDTree

    module = importlib.import_module("catpose.geometry.icp")
    threads_seen, exact = [], []

    class Recording(module.KDTree):
        def __init__(self, points, *args, **options):
            super().__init__(points, *args, **options)
            self.reference = cKDTree(points)

        def query(self, points, *args, **options):
            threads_seen.append(torch.get_num_threads())
            found, index = super().query(points, *args, **options)
            reference, reference_index = self.reference.query(points)
            exact.append(
                np.array_equal(found, reference) and np.array_equal(index, reference_index)
            )
            return found, index

    monkeypatch.setattr(module, "KDTree", Recording)
    dst = _perturbation().apply(model_points[model_points[:, 0] > 0])
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        icp_detailed(model_points, dst, estimate_scale=True, max_iterations=5)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert threads_seen and set(threads_seen) == {1}
    assert all(exact)
