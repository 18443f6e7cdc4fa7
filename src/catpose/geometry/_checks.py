"""Argument checks shared by the geometry modules (internal)."""

from __future__ import annotations

import torch

from catpose.errors import InputError

__all__ = ["check_tensor", "check_finite", "float_dtype"]


def check_tensor(
    value: object, name: str, trailing: tuple[int, ...] = (), min_dim: int | None = None
) -> torch.Tensor:
    """Check that ``value`` is a floating torch tensor ending in ``trailing`` dims.

    Args:
        value: The argument to check.
        name: Its name, for the error message.
        trailing: Required trailing dimension sizes (``-1`` for any size).
        min_dim: Minimum number of dimensions (default ``len(trailing)``).

    Returns:
        ``value`` itself.

    Raises:
        InputError: not a tensor, not float32/float64, or the wrong shape.
    """
    if not isinstance(value, torch.Tensor):
        raise InputError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    if value.dtype not in (torch.float32, torch.float64):
        raise InputError(f"{name} must be float32 or float64, got {value.dtype}")
    need = len(trailing) if min_dim is None else min_dim
    if value.dim() < need:
        raise InputError(
            f"{name} must have at least {need} dimensions (..., {_fmt(trailing)}), "
            f"got shape {tuple(value.shape)}"
        )
    if trailing:
        actual = tuple(value.shape[-len(trailing) :])
        if any(want not in (-1, got) for want, got in zip(trailing, actual, strict=True)):
            raise InputError(
                f"{name} must have shape (..., {_fmt(trailing)}), got {tuple(value.shape)}"
            )
    return value


def check_finite(value: torch.Tensor, name: str) -> torch.Tensor:
    """Raise :class:`InputError` when ``value`` holds NaN or infinity."""
    if not bool(torch.isfinite(value).all()):
        raise InputError(f"{name} contains NaN or infinite values")
    return value


def float_dtype(*tensors: torch.Tensor) -> torch.dtype:
    """float64 if any tensor is float64, else float32."""
    return torch.float64 if any(t.dtype == torch.float64 for t in tensors) else torch.float32


def _fmt(trailing: tuple[int, ...]) -> str:
    return ", ".join("*" if size == -1 else str(size) for size in trailing)
