"""Rotations against scipy.spatial.transform (an independent implementation)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.errors import InputError
from catpose.geometry import (
    axis_angle_to_matrix,
    geodesic_angle,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    matrix_to_rotation_6d,
    quaternion_distance,
    quaternion_to_matrix,
    random_quaternions,
    random_rotations,
    rotation_6d_to_matrix,
    rotation_about_y,
    y_axis_angle,
)

SCIPY = Rotation.random(64, random_state=3)


def _special_rotations() -> np.ndarray:
    """Identity, 180-degree turns about every axis and near-identity rotations."""
    vecs = [[0, 0, 0], [math.pi, 0, 0], [0, math.pi, 0], [0, 0, math.pi],
            [math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0], [1e-7, -2e-7, 3e-7]]  # fmt: skip
    return Rotation.from_rotvec(vecs).as_matrix()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_quaternion_to_matrix_matches_scipy(dtype):
    quat_xyzw = SCIPY.as_quat()
    quat_wxyz = torch.tensor(np.roll(quat_xyzw, 1, axis=1), dtype=dtype)
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    np.testing.assert_allclose(quaternion_to_matrix(quat_wxyz).numpy(), SCIPY.as_matrix(), atol=tol)


def test_matrix_to_quaternion_matches_scipy_up_to_sign():
    matrices = np.concatenate([SCIPY.as_matrix(), _special_rotations()])
    ours = matrix_to_quaternion(torch.tensor(matrices)).numpy()
    ref = np.roll(Rotation.from_matrix(matrices).as_quat(), 1, axis=1)
    sign = np.sign((ours * ref).sum(-1, keepdims=True))
    np.testing.assert_allclose(ours, sign * ref, atol=1e-10)
    assert (ours[:, 0] >= 0).all()


def test_axis_angle_round_trips_and_matches_scipy():
    rotvec = SCIPY.as_rotvec()
    np.testing.assert_allclose(
        axis_angle_to_matrix(torch.tensor(rotvec)).numpy(), SCIPY.as_matrix(), atol=1e-12
    )
    back = matrix_to_axis_angle(torch.tensor(SCIPY.as_matrix())).numpy()
    np.testing.assert_allclose(back, rotvec, atol=1e-9)
    special = _special_rotations()
    np.testing.assert_allclose(
        axis_angle_to_matrix(matrix_to_axis_angle(torch.tensor(special))).numpy(),
        special,
        atol=1e-9,
    )


def test_axis_angle_gradient_is_finite_at_zero():
    zero = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    axis_angle_to_matrix(zero).sum().backward()
    assert torch.isfinite(zero.grad).all()
    torch.autograd.gradcheck(
        axis_angle_to_matrix,
        (torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64, requires_grad=True),),
    )


def test_rotation_6d_round_trip_and_gram_schmidt():
    matrices = torch.tensor(SCIPY.as_matrix())
    np.testing.assert_allclose(
        rotation_6d_to_matrix(matrix_to_rotation_6d(matrices)).numpy(), matrices.numpy(), atol=1e-12
    )
    # Hand-worked: first column along a1, second the part of a2 orthogonal to it.
    r = rotation_6d_to_matrix(torch.tensor([2.0, 0, 0, 1.0, 3.0, 0], dtype=torch.float64))
    np.testing.assert_allclose(r.numpy(), np.eye(3), atol=1e-12)
    with pytest.raises(InputError):
        rotation_6d_to_matrix(torch.tensor([1.0, 0, 0, 2.0, 0, 0]))


def test_geodesic_angle_matches_scipy_magnitude():
    other = Rotation.random(64, random_state=4)
    expected = (SCIPY * other.inv()).magnitude()
    ours = geodesic_angle(torch.tensor(SCIPY.as_matrix()), torch.tensor(other.as_matrix())).numpy()
    np.testing.assert_allclose(ours, expected, atol=1e-9)
    near_pi = Rotation.from_rotvec([[0, 0, math.pi - 1e-6]]).as_matrix()
    assert (
        abs(
            float(geodesic_angle(torch.tensor(near_pi), torch.eye(3, dtype=torch.float64)[None])[0])
            - (math.pi - 1e-6)
        )
        < 1e-8
    )


def test_y_axis_angle_ignores_rotation_about_y():
    base = torch.tensor(SCIPY.as_matrix()[:8])
    spun = base @ rotation_about_y(torch.linspace(0, 6, 8, dtype=torch.float64))
    assert y_axis_angle(base, spun).abs().max() < 1e-7
    tilt = torch.tensor(Rotation.from_rotvec([[0.3, 0, 0]]).as_matrix())
    assert abs(float(y_axis_angle(base[:1] @ tilt, base[:1])[0]) - 0.3) < 1e-9
    # rotation_about_y agrees with scipy's convention for +y.
    np.testing.assert_allclose(
        rotation_about_y(torch.tensor([0.7], dtype=torch.float64)).numpy(),
        Rotation.from_rotvec([[0, 0.7, 0]]).as_matrix(),
        atol=1e-12,
    )


def test_quaternion_distance_treats_q_and_minus_q_alike():
    q = random_quaternions(16, seed=1, dtype=torch.float64)
    assert quaternion_distance(q, -q).abs().max() < 1e-12
    p = random_quaternions(16, seed=2, dtype=torch.float64)
    expected = np.minimum(np.linalg.norm(q - p, axis=1), np.linalg.norm(q + p, axis=1))
    np.testing.assert_allclose(quaternion_distance(q, p).numpy(), expected)


def test_random_rotations_are_seeded_proper_and_uniform():
    a = random_rotations(4000, seed=7, dtype=torch.float64)
    b = random_rotations(4000, seed=7, dtype=torch.float64)
    assert torch.equal(a, b)
    assert not torch.equal(a, random_rotations(4000, seed=8, dtype=torch.float64))
    np.testing.assert_allclose(torch.linalg.det(a).numpy(), 1.0, atol=1e-12)
    eye = torch.eye(3, dtype=torch.float64)
    assert (a @ a.transpose(1, 2) - eye).abs().max() < 1e-12
    # Haar measure: the rotation angle has density (1 - cos t) / pi on [0, pi], so
    # E[cos t] = -1/2 and the rotated x axis is uniform on the sphere (mean 0).
    angles = geodesic_angle(a, eye.expand_as(a)).numpy()
    assert abs(np.cos(angles).mean() + 0.5) < 0.03
    assert np.abs(a[:, :, 0].mean(0).numpy()).max() < 0.05
