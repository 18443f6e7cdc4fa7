"""Affine transforms ``p -> A @ p + t`` (batched, differentiable): a pose whose object
is also stretched along its own axes, ``A = s R diag(stretch)``
(:meth:`Affine.stretched`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.similarity import Similarity

__all__ = ["Affine"]


@dataclass(frozen=True)
class Affine:
    """A batch of affine transforms ``p_out = linear @ p + translation``.

    Attributes:
        linear: ``(..., 3, 3)`` invertible linear parts.
        translation: ``(..., 3)`` translations.
    """

    linear: torch.Tensor
    translation: torch.Tensor

    def __post_init__(self) -> None:
        check_tensor(self.linear, "linear", (3, 3))
        check_tensor(self.translation, "translation", (3,))
        if self.translation.shape[:-1] != self.linear.shape[:-2]:
            raise InputError(
                f"Affine parts disagree on the batch shape: linear {tuple(self.linear.shape)}, "
                f"translation {tuple(self.translation.shape)}"
            )

    @classmethod
    def stretched(cls, pose: Similarity, stretch: torch.Tensor) -> Affine:
        """``pose`` applied after stretching the object by ``stretch`` along its own axes:
        ``p -> s R (stretch * p) + t``.

        Args:
            pose: Object-to-camera similarity, batch shape ``(...)``.
            stretch: ``(..., 3)`` positive per-axis factors (object frame).

        Raises:
            InputError: ``stretch`` is not positive and finite, or its shape is wrong.
        """
        check_tensor(stretch, "stretch", (3,))
        check_finite(stretch, "stretch")
        if stretch.shape[:-1] != pose.batch_shape or not bool((stretch > 0).all()):
            raise InputError(
                f"stretch must be positive (..., 3) factors matching the pose's batch shape "
                f"{tuple(pose.batch_shape)}, got {stretch.tolist()}"
            )
        linear = pose.scale[..., None, None] * pose.rotation * stretch[..., None, :]
        return cls(linear, pose.translation)

    @property
    def batch_shape(self) -> torch.Size:
        return self.linear.shape[:-2]

    @property
    def dtype(self) -> torch.dtype:
        return self.linear.dtype

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """``(..., N, 3)`` points -> ``(..., N, 3)`` points ``A p + t``."""
        check_tensor(points, "points", (-1, 3))
        return points @ self.linear.transpose(-1, -2) + self.translation[..., None, :]

    def inverse(self) -> Affine:
        """The inverse transform ``p -> A^-1 (p - t)``."""
        inverse = torch.linalg.inv(self.linear)
        return Affine(inverse, -(inverse @ self.translation[..., None])[..., 0])

    def matrix(self) -> torch.Tensor:
        """The ``(..., 4, 4)`` homogeneous matrix ``[[A, t], [0, 1]]``."""
        out = torch.zeros(self.batch_shape + (4, 4), dtype=self.dtype, device=self.linear.device)
        out[..., :3, :3] = self.linear
        out[..., :3, 3] = self.translation
        out[..., 3, 3] = 1.0
        return out

    def to(self, dtype: torch.dtype) -> Affine:
        """The same transforms in another floating dtype."""
        return Affine(self.linear.to(dtype), self.translation.to(dtype))

    def detach(self) -> Affine:
        """The same transforms, cut from the autograd graph."""
        return Affine(self.linear.detach(), self.translation.detach())
