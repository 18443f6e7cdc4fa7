"""Affine maps: a stretched pose against NumPy, its inverse, its checks."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.errors import InputError
from catpose.geometry import Affine, Similarity


def _pose():
    rotation = torch.tensor(Rotation.from_rotvec([0.3, -0.8, 0.5]).as_matrix())
    return Similarity(
        torch.tensor(0.4, dtype=torch.float64), rotation, torch.tensor([0.1, -0.2, 0.9]).double()
    )


def test_a_stretched_pose_stretches_along_the_objects_axes_then_poses():
    """``Affine.stretched(pose, k).apply(p) = s R (k * p) + t``, written out in NumPy."""
    pose, stretch = _pose(), torch.tensor([1.3, 0.7, 1.1], dtype=torch.float64)
    points = torch.randn(50, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    expected = (
        0.4 * (points.numpy() * stretch.numpy()) @ pose.rotation.numpy().T
        + pose.translation.numpy()
    )
    moved = Affine.stretched(pose, stretch).apply(points)
    np.testing.assert_allclose(moved.numpy(), expected, atol=1e-12)
    ones = Affine.stretched(pose, torch.ones(3, dtype=torch.float64))
    np.testing.assert_allclose(ones.apply(points).numpy(), pose.apply(points).numpy(), atol=1e-12)


def test_the_inverse_and_the_matrix_agree_with_numpy():
    affine = Affine.stretched(_pose(), torch.tensor([1.3, 0.7, 1.1], dtype=torch.float64))
    matrix = affine.matrix().numpy()
    np.testing.assert_allclose(affine.inverse().matrix().numpy(), np.linalg.inv(matrix), atol=1e-12)
    points = torch.randn(20, 3, dtype=torch.float64)
    np.testing.assert_allclose(affine.inverse().apply(affine.apply(points)).numpy(),
                               points.numpy(), atol=1e-12)  # fmt: skip
    assert affine.to(torch.float32).dtype == torch.float32
    assert affine.detach().batch_shape == ()


@pytest.mark.parametrize(
    "stretch", [[1.0, 0.0, 1.0], [1.0, -1.0, 1.0], [1.0, float("nan"), 1.0], [1.0, 2.0]]
)
def test_a_stretch_must_be_three_positive_factors(stretch):
    with pytest.raises(InputError, match="stretch"):
        Affine.stretched(_pose(), torch.tensor(stretch, dtype=torch.float64))


def test_the_parts_must_agree_on_the_batch_shape():
    with pytest.raises(InputError, match="batch shape"):
        Affine(torch.eye(3).expand(2, 3, 3), torch.zeros(3))
