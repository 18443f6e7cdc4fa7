"""Free-form deformation by a Bernstein lattice (render-and-compare's free shape fit).

A lattice of ``(degree + 1)^3`` control points spans the mesh's bounding box; moving
control point ``(i, j, k)`` by ``c_ijk`` moves a vertex at box coordinates
``u = (u_x, u_y, u_z)`` in ``[0, 1]^3`` by ``sum_ijk B_i(u_x) B_j(u_y) B_k(u_z) c_ijk``,
with ``B`` the Bernstein polynomials of ``degree`` (Sederberg and Parry's free-form
deformation). The displacement is smooth and low-frequency (a polynomial of the box
coordinates): it widens or narrows a region of the mesh, such as a lens, a rim or a
wall, rather than single vertices, and a control point no pixel constrains is held at
zero offset by the objective's prior. The weights depend only on the unmoved vertices, so
they are computed once per refinement (:func:`lattice_weights`) and the deformation is
one matrix product per step (:func:`lattice_offsets`).
"""

from __future__ import annotations

import math

import torch

from catpose.errors import InputError

__all__ = ["bernstein_basis", "lattice_offsets", "lattice_weights"]


def bernstein_basis(u: torch.Tensor, degree: int) -> torch.Tensor:
    """The Bernstein polynomials of ``degree`` at ``u``.

    Args:
        u: ``(M,)`` coordinates in ``[0, 1]``.
        degree: Polynomial degree ``n >= 1``.

    Returns:
        ``(M, n + 1)``: ``C(n, i) u^i (1 - u)^(n - i)``; each row sums to 1.
    """
    k = torch.arange(degree + 1, dtype=u.dtype)
    binomial = torch.tensor([math.comb(degree, i) for i in range(degree + 1)], dtype=u.dtype)
    return binomial * u[:, None] ** k * (1 - u[:, None]) ** (degree - k)


def lattice_weights(vertices: torch.Tensor, degree: int) -> torch.Tensor:
    """Each vertex's weights on the control points of a lattice over their bounding box.

    Args:
        vertices: ``(M, 3)`` points (a mesh's vertices).
        degree: Bernstein degree per axis (``>= 1``; ``(degree + 1)^3`` control points).

    Returns:
        ``(M, (degree + 1)^3)`` weights (rows sum to 1), control points ordered x-major:
        index ``(i * (degree + 1) + j) * (degree + 1) + k`` for ``(i, j, k)`` along
        ``(x, y, z)``. An axis of zero extent gets ``u = 0``.

    Raises:
        InputError: ``vertices`` not ``(M, 3)`` with ``M >= 1``, or ``degree`` not an
            integer ``>= 1``.
    """
    if vertices.ndim != 2 or vertices.shape[0] < 1 or vertices.shape[1] != 3:
        raise InputError(f"vertices must be (M, 3) with M >= 1, got {tuple(vertices.shape)}")
    if not (isinstance(degree, int) and degree >= 1):
        raise InputError(f"lattice degree must be an integer >= 1, got {degree!r}")
    low, high = vertices.amin(0), vertices.amax(0)
    extent = high - low
    u = torch.where(extent > 0, (vertices - low) / extent.clamp_min(1e-12), 0.0).clamp(0, 1)
    bx, by, bz = (bernstein_basis(u[:, axis], degree) for axis in range(3))
    weights = bx[:, :, None, None] * by[:, None, :, None] * bz[:, None, None, :]
    return weights.reshape(vertices.shape[0], -1)


def lattice_offsets(weights: torch.Tensor, control: torch.Tensor) -> torch.Tensor:
    """The vertices' displacements for control-point offsets ``control``.

    Args:
        weights: ``(M, K)`` from :func:`lattice_weights`.
        control: ``(K, 3)`` control-point offsets (the mesh's units).

    Returns:
        ``(M, 3)`` displacements (differentiable in ``control``).

    Raises:
        InputError: the shapes do not match.
    """
    if control.shape != (weights.shape[1], 3):
        raise InputError(
            f"control must be ({weights.shape[1]}, 3) for these weights, got {tuple(control.shape)}"
        )
    return weights.to(control.dtype) @ control
