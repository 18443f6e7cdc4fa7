"""Plane fitting against constructed planes with outliers and a numpy SVD refit."""

import numpy as np
import pytest
import torch

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry.plane import fit_plane


def _plane_with_clutter(seed, n_plane=600, n_clutter=400, noise=0.002):
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    point_on = np.array([0.1, -0.2, 1.2])
    ab = rng.uniform(-0.5, 0.5, (n_plane, 2))
    plane = (
        point_on + ab[:, :1] * u + ab[:, 1:] * v + noise * rng.normal(size=(n_plane, 1)) * normal
    )
    clutter = point_on + rng.uniform(-0.5, 0.5, (n_clutter, 3)) + 0.1 * normal
    return np.concatenate([plane, clutter]), normal, point_on, n_plane


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_finds_the_plane_under_40_percent_clutter(seed):
    points, normal, point_on, n_plane = _plane_with_clutter(seed)
    fit = fit_plane(torch.tensor(points), 0.01, generator=torch.Generator().manual_seed(seed))
    found = fit.plane.normal.numpy()
    assert abs(found @ normal) > 1 - 1e-4
    # the normal points to the origin's side; the offset is the origin's distance
    assert fit.plane.offset > 0
    np.testing.assert_allclose(fit.plane.offset, abs(point_on @ normal), atol=2e-3)
    # inliers: the plane points and hardly any clutter (hand count of the construction)
    inliers = fit.inliers.numpy()
    assert inliers[:n_plane].mean() > 0.99
    assert inliers[n_plane:].mean() < 0.1
    # refit equals numpy's total least squares on the same inliers
    chosen = points[inliers]
    centred = chosen - chosen.mean(0)
    expected = np.linalg.svd(centred)[2][-1]
    assert abs(abs(expected @ found) - 1) < 1e-9


def test_distances_are_signed_towards_the_normal():
    points, normal, point_on, _ = _plane_with_clutter(5, n_clutter=0, noise=0.0)
    plane = fit_plane(torch.tensor(points), 0.01, generator=torch.Generator().manual_seed(0)).plane
    n = plane.normal.numpy()
    probe = torch.tensor(np.stack([point_on + 0.05 * n, point_on - 0.02 * n]))
    np.testing.assert_allclose(plane.distances(probe).numpy(), [0.05, -0.02], atol=1e-9)
    np.testing.assert_allclose(float(plane.distances(torch.zeros(1, 3))[0]), plane.offset)


def test_bad_input_is_refused():
    with pytest.raises(InputError):
        fit_plane(torch.zeros(10, 2), 0.01)
    with pytest.raises(InputError, match="threshold"):
        fit_plane(torch.randn(10, 3), 0.0)
    with pytest.raises(DegenerateInputError):
        fit_plane(torch.randn(2, 3), 0.01)
    with pytest.raises(DegenerateInputError, match="collinear"):
        line = torch.linspace(0, 1, 20, dtype=torch.float64)[:, None] * torch.tensor(
            [[1.0, 2.0, 3.0]], dtype=torch.float64
        )
        fit_plane(line, 0.01)
    with pytest.raises(InputError):
        fit_plane(torch.tensor([[0.0, 0.0, float("nan")]] * 5), 0.01)
