"""Rotation representations and distances (batched, differentiable).

Conventions: rotation matrices act on column vectors (``p' = R @ p``); quaternions
are scalar-first ``(w, x, y, z)`` unit quaternions (scipy uses ``(x, y, z, w)``);
axis-angle vectors are ``angle * unit_axis`` with the angle in radians; the 6D
representation (Zhou et al. 2019) is the first two *columns* of the matrix,
concatenated. All functions accept any leading batch shape ``(...)``.
"""

from __future__ import annotations

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_tensor

__all__ = [
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "axis_angle_to_quaternion",
    "quaternion_to_axis_angle",
    "axis_angle_to_matrix",
    "matrix_to_axis_angle",
    "rotation_6d_to_matrix",
    "matrix_to_rotation_6d",
    "rotation_about_y",
    "geodesic_angle",
    "y_axis_angle",
    "quaternion_distance",
    "random_quaternions",
    "random_rotations",
]


def quaternion_to_matrix(quaternions: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of quaternions (normalised first).

    Args:
        quaternions: ``(..., 4)`` as ``(w, x, y, z)``; need not be unit length.

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    check_tensor(quaternions, "quaternions", (4,))
    q = quaternions / quaternions.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(matrices: torch.Tensor) -> torch.Tensor:
    """Unit quaternions of rotation matrices, with ``w >= 0``.

    Uses the numerically best of the four closed forms (largest diagonal term) per
    matrix, so it is accurate for every rotation including 180°.

    Args:
        matrices: ``(..., 3, 3)`` rotation matrices.

    Returns:
        ``(..., 4)`` quaternions ``(w, x, y, z)``.
    """
    check_tensor(matrices, "matrices", (3, 3))
    m = matrices
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    diag = torch.stack(
        (1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), -1
    )
    # Four times the selected component; the selected one is >= 2, others only clamped.
    four = 2 * torch.sqrt(diag.clamp(min=1e-12))
    fw, fx, fy, fz = four.unbind(-1)
    candidates = torch.stack(
        (
            torch.stack((fw * fw / 4, m21 - m12, m02 - m20, m10 - m01), -1) / fw[..., None],
            torch.stack((m21 - m12, fx * fx / 4, m01 + m10, m02 + m20), -1) / fx[..., None],
            torch.stack((m02 - m20, m01 + m10, fy * fy / 4, m12 + m21), -1) / fy[..., None],
            torch.stack((m10 - m01, m02 + m20, m12 + m21, fz * fz / 4), -1) / fz[..., None],
        ),
        dim=-2,
    )
    best = diag.argmax(dim=-1)
    index = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(candidates, -2, index).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_quaternion(axis_angle: torch.Tensor) -> torch.Tensor:
    """Quaternions of axis-angle vectors.

    Args:
        axis_angle: ``(..., 3)``, direction = axis, norm = angle in radians.

    Returns:
        ``(..., 4)`` unit quaternions ``(w, x, y, z)``.
    """
    check_tensor(axis_angle, "axis_angle", (3,))
    angle_sq = (axis_angle * axis_angle).sum(-1, keepdim=True)
    small = angle_sq < 1e-8
    angle = torch.sqrt(torch.where(small, torch.ones_like(angle_sq), angle_sq))
    # sin(angle/2)/angle, with its Taylor series near zero (keeps gradients finite).
    ratio = torch.where(small, 0.5 - angle_sq / 48.0, torch.sin(angle / 2) / angle)
    half_cos = torch.where(small, 1 - angle_sq / 8.0, torch.cos(angle / 2))
    return torch.cat((half_cos, axis_angle * ratio), dim=-1)


def quaternion_to_axis_angle(quaternions: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors of quaternions, angle in ``[0, pi]``.

    Args:
        quaternions: ``(..., 4)`` as ``(w, x, y, z)``; need not be unit length.

    Returns:
        ``(..., 3)`` axis-angle vectors.
    """
    check_tensor(quaternions, "quaternions", (4,))
    q = quaternions / quaternions.norm(dim=-1, keepdim=True)
    q = torch.where(q[..., :1] < 0, -q, q)
    vec = q[..., 1:]
    sin_sq = (vec * vec).sum(-1, keepdim=True)
    small = sin_sq < 1e-12
    sin_half = torch.sqrt(torch.where(small, torch.ones_like(sin_sq), sin_sq))
    angle = 2 * torch.atan2(sin_half, q[..., :1])
    # angle / sin(angle/2) -> 2 / cos(angle/2) as the angle goes to zero.
    scale = torch.where(small, 2.0 / q[..., :1], angle / sin_half)
    return vec * scale


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of axis-angle vectors: ``(..., 3) -> (..., 3, 3)``."""
    return quaternion_to_matrix(axis_angle_to_quaternion(axis_angle))


def matrix_to_axis_angle(matrices: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors of rotation matrices: ``(..., 3, 3) -> (..., 3)``."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrices))


def rotation_6d_to_matrix(rotation_6d: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from the continuous 6D representation (Gram-Schmidt).

    Args:
        rotation_6d: ``(..., 6)``: two 3-vectors, the (unnormalised) first and second
            columns of the matrix.

    Returns:
        ``(..., 3, 3)`` rotation matrices whose first column is parallel to the first
        3-vector and whose second lies in the plane of both.

    Raises:
        InputError: the two vectors are (nearly) parallel or zero.
    """
    check_tensor(rotation_6d, "rotation_6d", (6,))
    a1, a2 = rotation_6d[..., :3], rotation_6d[..., 3:]
    n1 = a1.norm(dim=-1, keepdim=True)
    b1 = a1 / n1
    a2_perp = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    n2 = a2_perp.norm(dim=-1, keepdim=True)
    if bool((n1 < 1e-12).any()) or bool((n2 < 1e-12).any()):
        raise InputError("rotation_6d has a zero first vector or two parallel vectors")
    b2 = a2_perp / n2
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_rotation_6d(matrices: torch.Tensor) -> torch.Tensor:
    """The 6D representation (first two columns): ``(..., 3, 3) -> (..., 6)``."""
    check_tensor(matrices, "matrices", (3, 3))
    return torch.cat((matrices[..., :, 0], matrices[..., :, 1]), dim=-1)


def rotation_about_y(angles: torch.Tensor) -> torch.Tensor:
    """Rotations about the +y axis (the NOCS symmetry axis).

    Args:
        angles: ``(...)`` angles in radians (right-handed about +y).

    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    if not isinstance(angles, torch.Tensor) or not angles.is_floating_point():
        raise InputError("angles must be a floating torch.Tensor")
    c, s = torch.cos(angles), torch.sin(angles)
    zero, one = torch.zeros_like(angles), torch.ones_like(angles)
    rows = (c, zero, s, zero, one, zero, -s, zero, c)
    return torch.stack(rows, dim=-1).reshape(angles.shape + (3, 3))


def geodesic_angle(rotation_1: torch.Tensor, rotation_2: torch.Tensor) -> torch.Tensor:
    """Angle of the relative rotation ``R1 R2^T`` (radians, in ``[0, pi]``).

    Equal to ``arccos((tr(R1 R2^T) - 1) / 2)`` but computed with ``atan2`` so that
    it is accurate near 0 and pi and has finite gradients away from 0.

    Args:
        rotation_1: ``(..., 3, 3)``.
        rotation_2: ``(..., 3, 3)``, broadcastable against ``rotation_1``.

    Returns:
        ``(...)`` angles in radians.
    """
    check_tensor(rotation_1, "rotation_1", (3, 3))
    check_tensor(rotation_2, "rotation_2", (3, 3))
    rel = rotation_1 @ rotation_2.transpose(-1, -2)
    cos = (rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    skew = torch.stack(
        (
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ),
        dim=-1,
    )
    sin = skew.norm(dim=-1) / 2
    return torch.atan2(sin, cos)


def y_axis_angle(rotation_1: torch.Tensor, rotation_2: torch.Tensor) -> torch.Tensor:
    """Angle between the rotated y axes ``R1 ŷ`` and ``R2 ŷ`` (radians).

    The rotation error of objects symmetric about their y axis (bottle, bowl, can,
    and mug with its handle hidden).

    Args:
        rotation_1: ``(..., 3, 3)``.
        rotation_2: ``(..., 3, 3)``, broadcastable against ``rotation_1``.

    Returns:
        ``(...)`` angles in ``[0, pi]``.
    """
    check_tensor(rotation_1, "rotation_1", (3, 3))
    check_tensor(rotation_2, "rotation_2", (3, 3))
    a, b = rotation_1[..., :, 1], rotation_2[..., :, 1]
    a, b = torch.broadcast_tensors(a, b)
    return torch.atan2(torch.linalg.cross(a, b, dim=-1).norm(dim=-1), (a * b).sum(-1))


def quaternion_distance(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """``min(|q1 - q2|, |q1 + q2|)``: a distance on rotations (q and -q are equal).

    Args:
        q1: ``(..., 4)`` unit quaternions.
        q2: ``(..., 4)``, broadcastable against ``q1``.

    Returns:
        ``(...)`` distances in ``[0, sqrt(2)]``.
    """
    check_tensor(q1, "q1", (4,))
    check_tensor(q2, "q2", (4,))
    return torch.minimum((q1 - q2).norm(dim=-1), (q1 + q2).norm(dim=-1))


def _generator(seed: int | None, generator: torch.Generator | None) -> torch.Generator | None:
    if generator is not None and seed is not None:
        raise InputError("give either seed or generator, not both")
    if seed is not None:
        return torch.Generator().manual_seed(int(seed))
    return generator


def random_quaternions(
    n: int,
    seed: int | None = None,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Uniformly distributed unit quaternions (normalised 4D Gaussians), ``w >= 0``.

    Args:
        n: How many.
        seed: Seed for a fresh generator (same seed, same output).
        generator: A torch generator to draw from instead of ``seed``.
        dtype: float32 or float64.

    Returns:
        ``(n, 4)`` quaternions ``(w, x, y, z)``.
    """
    if int(n) < 0:
        raise InputError(f"n must be non-negative, got {n}")
    gen = _generator(seed, generator)
    q = torch.randn(int(n), 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, :1] < 0, -q, q)
    return q.to(dtype)


def random_rotations(
    n: int,
    seed: int | None = None,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Uniformly distributed (Haar) rotation matrices, ``(n, 3, 3)``; see
    :func:`random_quaternions` for the arguments."""
    return quaternion_to_matrix(random_quaternions(n, seed, generator=generator, dtype=dtype))
