"""Similarity transforms ``p -> s * R @ p + t`` (batched, differentiable)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor

__all__ = ["Similarity"]


@dataclass(frozen=True)
class Similarity:
    """A batch of similarity transforms ``p_out = scale * rotation @ p + translation``.

    For a pose in catpose, ``p_cam = s R p_obj + t`` maps the normalised object frame
    to the camera frame, ``s`` being the object's metric bounding-box diagonal.

    Attributes:
        scale: ``(...)`` positive scale factors.
        rotation: ``(..., 3, 3)`` rotation matrices.
        translation: ``(..., 3)`` translations.
    """

    scale: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor

    def __post_init__(self) -> None:
        check_tensor(self.rotation, "rotation", (3, 3))
        check_tensor(self.translation, "translation", (3,))
        if not isinstance(self.scale, torch.Tensor) or not self.scale.is_floating_point():
            raise InputError("scale must be a floating torch.Tensor")
        batch = self.rotation.shape[:-2]
        if self.translation.shape[:-1] != batch or self.scale.shape != batch:
            raise InputError(
                f"Similarity parts disagree on the batch shape: scale {tuple(self.scale.shape)}, "
                f"rotation {tuple(self.rotation.shape)}, "
                f"translation {tuple(self.translation.shape)}"
            )

    # ------------------------------------------------------------------ constructors
    @classmethod
    def identity(
        cls, batch_shape: tuple[int, ...] = (), dtype: torch.dtype = torch.float32
    ) -> Similarity:
        """The identity, repeated over ``batch_shape``."""
        eye = torch.eye(3, dtype=dtype).expand(batch_shape + (3, 3)).clone()
        return cls(
            torch.ones(batch_shape, dtype=dtype), eye, torch.zeros(batch_shape + (3,), dtype=dtype)
        )

    @classmethod
    def from_matrix(cls, matrix: torch.Tensor, atol: float = 1e-4) -> Similarity:
        """Split a 4x4 ``sRT`` matrix (3x3 block ``s R``, last column ``t``).

        The scale is ``cbrt(det(sR))``, as in the NOCS evaluation code.

        Args:
            matrix: ``(..., 4, 4)`` similarity matrices.
            atol: Tolerance on ``R R^T = I`` after removing the scale.

        Raises:
            InputError: the 3x3 block is not a positive multiple of a rotation.
        """
        check_tensor(matrix, "matrix", (4, 4))
        check_finite(matrix, "matrix")
        block = matrix[..., :3, :3]
        det = torch.linalg.det(block)
        if bool((det <= 0).any()):
            raise InputError("matrix: the 3x3 block has a non-positive determinant (not s*R)")
        scale = torch.pow(det, 1.0 / 3.0)
        rotation = block / scale[..., None, None]
        eye = torch.eye(3, dtype=matrix.dtype)
        error = (rotation @ rotation.transpose(-1, -2) - eye).abs().amax()
        if float(error) > atol:
            raise InputError(
                f"matrix: the 3x3 block is not a uniform scale times a rotation "
                f"(|R R^T - I| = {float(error):.2e})"
            )
        return cls(scale, rotation, matrix[..., :3, 3])

    # ------------------------------------------------------------------ properties
    @property
    def batch_shape(self) -> torch.Size:
        return self.rotation.shape[:-2]

    @property
    def dtype(self) -> torch.dtype:
        return self.rotation.dtype

    # ------------------------------------------------------------------ operations
    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """Transform points.

        Args:
            points: ``(..., N, 3)`` whose leading dims broadcast against the batch shape.

        Returns:
            ``(..., N, 3)`` transformed points ``s R p + t``.
        """
        check_tensor(points, "points", (-1, 3))
        rotated = points @ self.rotation.transpose(-1, -2)
        return self.scale[..., None, None] * rotated + self.translation[..., None, :]

    def compose(self, other: Similarity) -> Similarity:
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        rotation = self.rotation @ other.rotation
        translation = (
            self.scale[..., None] * (self.rotation @ other.translation[..., None])[..., 0]
            + self.translation
        )
        return Similarity(self.scale * other.scale, rotation, translation)

    def inverse(self) -> Similarity:
        """The inverse transform ``p -> R^T (p - t) / s``."""
        rotation_t = self.rotation.transpose(-1, -2)
        translation = -(rotation_t @ self.translation[..., None])[..., 0] / self.scale[..., None]
        return Similarity(1.0 / self.scale, rotation_t, translation)

    def matrix(self) -> torch.Tensor:
        """The ``(..., 4, 4)`` homogeneous matrix ``[[s R, t], [0, 1]]``."""
        out = torch.zeros(self.batch_shape + (4, 4), dtype=self.dtype, device=self.rotation.device)
        out[..., :3, :3] = self.scale[..., None, None] * self.rotation
        out[..., :3, 3] = self.translation
        out[..., 3, 3] = 1.0
        return out

    def to(self, dtype: torch.dtype) -> Similarity:
        """The same transforms in another floating dtype."""
        return Similarity(self.scale.to(dtype), self.rotation.to(dtype), self.translation.to(dtype))

    def detach(self) -> Similarity:
        """The same transforms, cut from the autograd graph."""
        return Similarity(self.scale.detach(), self.rotation.detach(), self.translation.detach())

    def __getitem__(self, index) -> Similarity:
        """Index the batch dimensions, e.g. ``sim[0]`` or ``sim[mask]``."""
        return Similarity(self.scale[index], self.rotation[index], self.translation[index])
