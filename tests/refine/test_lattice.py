"""The Bernstein lattice of render-and-compare's free-form fit, against scipy and
hand-worked properties of Bernstein polynomials."""

import numpy as np
import pytest
import torch
from scipy.stats import binom

from catpose.errors import InputError
from catpose.refine.lattice import bernstein_basis, lattice_offsets, lattice_weights


@pytest.mark.parametrize("degree", [1, 2, 3, 5])
def test_the_basis_is_the_binomial_distributions_probabilities(degree):
    """``B_i(u)`` is the probability of ``i`` successes in ``degree`` trials of chance
    ``u`` (scipy's binomial pmf), and the polynomials sum to 1."""
    u = torch.linspace(0, 1, 17, dtype=torch.float64)
    basis = bernstein_basis(u, degree).numpy()
    expected = binom.pmf(np.arange(degree + 1)[None], degree, u.numpy()[:, None])
    np.testing.assert_allclose(basis, expected, atol=1e-12)
    np.testing.assert_allclose(basis.sum(1), 1.0, atol=1e-12)


def _box_points(seed=0):
    generator = np.random.default_rng(seed)
    low, high = np.array([-0.3, -0.2, -0.1]), np.array([0.4, 0.25, 0.3])
    points = generator.uniform(low, high, size=(200, 3))
    points[:2] = [low, high]  # the box's corners: the box is exactly [low, high]
    return torch.tensor(points), low, high


def test_control_offsets_of_an_affine_map_move_the_vertices_by_that_map():
    """Linear precision (``sum_i B_i(u) i / n = u``): control offsets ``A p + b`` at the
    grid points ``p = (i, j, k) / n`` move a vertex at box coordinates ``u`` by exactly
    ``A u + b``, worked out here by hand from the box's corners."""
    points, low, high = _box_points()
    degree = 3
    weights = lattice_weights(points, degree)
    np.testing.assert_allclose(weights.sum(1).numpy(), 1.0, atol=1e-12)
    matrix = torch.tensor([[0.1, -0.2, 0.05], [0.3, 0.0, -0.1], [0.0, 0.07, 0.2]])
    shift = torch.tensor([0.01, -0.02, 0.03])
    steps = np.arange(degree + 1) / degree
    grid = np.array([[i, j, k] for i in steps for j in steps for k in steps])  # x-major
    control = torch.tensor(grid) @ matrix.double().T + shift.double()
    u = (points.numpy() - low) / (high - low)
    expected = u @ matrix.double().numpy().T + shift.double().numpy()
    np.testing.assert_allclose(lattice_offsets(weights, control).numpy(), expected, atol=1e-12)


def test_one_control_point_moves_each_vertex_by_its_tensor_product_weight():
    """Moving control point ``(i, j, k)`` alone moves a vertex by the product of the
    three binomial probabilities of its box coordinates (scipy), and not at all a
    vertex on a face of the box the point is not on (``B_i(0) = 0`` for ``i > 0``)."""
    points, low, high = _box_points(seed=1)
    degree, (i, j, k) = 2, (1, 2, 0)
    control = torch.zeros((degree + 1) ** 3, 3, dtype=torch.float64)
    control[(i * (degree + 1) + j) * (degree + 1) + k] = torch.tensor([0.0, 0.0, 1.0])
    moved = lattice_offsets(lattice_weights(points, degree), control).numpy()
    u = (points.numpy() - low) / (high - low)
    expected = (binom.pmf(i, degree, u[:, 0]) * binom.pmf(j, degree, u[:, 1])
                * binom.pmf(k, degree, u[:, 2]))  # fmt: skip
    np.testing.assert_allclose(moved[:, 2], expected, atol=1e-12)
    np.testing.assert_allclose(moved[:, :2], 0.0, atol=1e-12)
    assert moved[0, 2] == 0.0  # the low corner: u_x = 0 and i = 1


def test_the_offsets_are_differentiable_in_the_control_points():
    points, _, _ = _box_points(seed=2)
    weights = lattice_weights(points[:20], 2)
    control = torch.randn(27, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: lattice_offsets(weights, c), (control,))


def test_a_flat_axis_gets_weight_on_its_first_layer_only():
    """Points in a plane (zero extent along z) sit at ``u_z = 0``: only the ``k = 0``
    control points move them."""
    points = torch.tensor([[0.0, 0.0, 0.5], [1.0, 0.3, 0.5], [0.2, 1.0, 0.5]], dtype=torch.float64)
    weights = lattice_weights(points, 2).reshape(3, 3, 3, 3)
    assert float(weights[..., 1:].abs().max()) == 0.0
    np.testing.assert_allclose(weights.sum((1, 2, 3)).numpy(), 1.0, atol=1e-12)


def test_bad_input_is_named():
    points, _, _ = _box_points()
    with pytest.raises(InputError, match="vertices"):
        lattice_weights(points[:, :2], 3)
    with pytest.raises(InputError, match="degree"):
        lattice_weights(points, 0)
    with pytest.raises(InputError, match="control"):
        lattice_offsets(lattice_weights(points, 2), torch.zeros(26, 3))
