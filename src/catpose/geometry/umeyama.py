"""Weighted least-squares similarity (Umeyama 1991), batched and differentiable.

The least-squares scale ``sum w <R xc, yc> / sum w |xc|^2`` is a regression slope: noise
in the correspondences (a pair matched to a nearby wrong point) adds to the denominator
and, on average, not to the numerator, so it shrinks the scale. ``symmetric_scale``
takes Horn's (1987) symmetric estimate instead, the ratio of the two clouds' weighted
spreads ``sqrt(sum w |yc|^2 / sum w |xc|^2)``: exact on noise-free pairs like the
least-squares one, and unchanged by pairs matched within the same visible surface.
"""

from __future__ import annotations

import torch

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.rotation import axis_angle_to_matrix
from catpose.geometry.similarity import Similarity

__all__ = ["umeyama"]

_COLLINEAR_RATIO = 1e-10


def umeyama(
    src: torch.Tensor,
    dst: torch.Tensor,
    weights: torch.Tensor | None = None,
    estimate_scale: bool = True,
    check_degenerate: bool = True,
    axis: torch.Tensor | None = None,
    symmetric_scale: bool = False,
) -> Similarity:
    """The similarity minimising ``sum_i w_i |dst_i - (s R src_i + t)|^2``.

    Solved in float64 whatever the input dtype (SVD of the weighted 3x3
    cross-covariance); reflections are excluded with ``diag(1, 1, -1)``, and
    ``s = tr(D S) / sum_i w_i |src_i - mean(src)|^2`` with weighted centroids.
    Differentiable in ``src``, ``dst`` and ``weights`` (away from repeated singular
    values of the cross-covariance).

    Args:
        src: ``(..., N, 3)`` source points.
        dst: ``(..., N, 3)`` corresponding target points.
        weights: ``(..., N)`` non-negative weights (default all ones); only their ratios
            matter.
        estimate_scale: If False, ``s = 1`` (a rigid fit, i.e. Kabsch).
        check_degenerate: Raise when a batch element has fewer than 3 non-collinear
            weighted source points. Disable only when degenerate groups are expected
            and handled by the caller (their result is then meaningless).
        axis: ``(3,)`` or ``(..., 3)`` direction: restrict ``R`` to rotations about it
            (e.g. the support plane's normal, for objects standing on it). The angle is
            the 2-D Procrustes solution of the centred points projected onto the plane
            normal to ``axis``, ``s = sum w (R xc).yc / sum w |xc|^2``.
        symmetric_scale: ``s = sqrt(sum w |yc|^2 / sum w |xc|^2)`` (Horn's symmetric
            scale, see the module docstring) instead of the least-squares one; ``R`` is
            the same, ``t = mean(dst) - s R mean(src)``.

    Returns:
        A :class:`Similarity` with batch shape ``(...)`` in the dtype of ``src``.

    Raises:
        InputError: shapes disagree, values are not finite, weights are negative or
            ``axis`` is not a non-zero 3-vector.
        DegenerateInputError: fewer than 3 non-collinear points carry weight.
    """
    check_tensor(src, "src", (-1, 3))
    check_tensor(dst, "dst", (-1, 3))
    if src.shape != dst.shape:
        raise InputError(
            f"src and dst must have the same shape, got {tuple(src.shape)} and {tuple(dst.shape)}"
        )
    check_finite(src, "src")
    check_finite(dst, "dst")
    out_dtype = src.dtype
    x = src.to(torch.float64)
    y = dst.to(torch.float64)
    if weights is None:
        w = torch.ones(x.shape[:-1], dtype=torch.float64, device=x.device)
    else:
        if not isinstance(weights, torch.Tensor) or weights.shape != src.shape[:-1]:
            got = (
                tuple(weights.shape)
                if isinstance(weights, torch.Tensor)
                else type(weights).__name__
            )
            raise InputError(f"weights must have shape {tuple(src.shape[:-1])}, got {got}")
        check_finite(weights, "weights")
        if bool((weights < 0).any()):
            raise InputError("weights must be non-negative")
        w = weights.to(torch.float64)
    total = w.sum(-1, keepdim=True)
    if check_degenerate:
        _check_support(x, w, total)
    w = w / total.clamp(min=torch.finfo(torch.float64).tiny)

    mean_x = (w[..., None] * x).sum(-2)
    mean_y = (w[..., None] * y).sum(-2)
    xc = x - mean_x[..., None, :]
    yc = y - mean_y[..., None, :]
    if axis is not None:
        return _about_axis(
            xc, yc, w, mean_x, mean_y, axis, estimate_scale, out_dtype, symmetric_scale
        )
    cov = (w[..., None] * yc).transpose(-1, -2) @ xc  # (..., 3, 3) = sum w y x^T
    u, sing, vh = torch.linalg.svd(cov)
    sign = torch.sign(torch.linalg.det(u) * torch.linalg.det(vh))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    fix = torch.ones_like(sing)
    fix = torch.cat((fix[..., :2], sign[..., None]), dim=-1)
    rotation = u @ (fix[..., :, None] * vh)
    if estimate_scale and symmetric_scale:
        scale = _spread_ratio(xc, yc, w)
    elif estimate_scale:
        var_x = (w * (xc * xc).sum(-1)).sum(-1)
        scale = (sing * fix).sum(-1) / var_x
    else:
        scale = torch.ones(rotation.shape[:-2], dtype=torch.float64, device=x.device)
    translation = mean_y - scale[..., None] * (rotation @ mean_x[..., None])[..., 0]
    return Similarity(scale.to(out_dtype), rotation.to(out_dtype), translation.to(out_dtype))


def _about_axis(
    xc: torch.Tensor,
    yc: torch.Tensor,
    w: torch.Tensor,
    mean_x: torch.Tensor,
    mean_y: torch.Tensor,
    axis: torch.Tensor,
    estimate_scale: bool,
    out_dtype: torch.dtype,
    symmetric_scale: bool = False,
) -> Similarity:
    """:func:`umeyama` with ``R`` a rotation about ``axis`` (normalised weights ``w``)."""
    if not isinstance(axis, torch.Tensor) or axis.shape[-1:] != (3,):
        got = tuple(axis.shape) if isinstance(axis, torch.Tensor) else type(axis).__name__
        raise InputError(f"axis must be a (..., 3) tensor, got {got}")
    check_finite(axis, "axis")
    a = axis.to(torch.float64).to(xc.device)
    norm = a.norm(dim=-1, keepdim=True)
    if bool((norm <= 1e-12).any()):
        raise InputError("axis must be a non-zero vector")
    a = (a / norm).expand(mean_x.shape)
    # R = cos(t) I + sin(t) [a]x + (1 - cos(t)) a a^T; the objective is linear in (cos, sin)
    # on the parts of the points normal to a: maximise cos(t) C + sin(t) S.
    xp = xc - (xc * a[..., None, :]).sum(-1, keepdim=True) * a[..., None, :]
    yp = yc - (yc * a[..., None, :]).sum(-1, keepdim=True) * a[..., None, :]
    cosine = (w * (xp * yp).sum(-1)).sum(-1)
    sine = (w * (torch.linalg.cross(a[..., None, :].expand_as(xp), xp) * yp).sum(-1)).sum(-1)
    rotation = axis_angle_to_matrix(a * torch.atan2(sine, cosine)[..., None])
    if estimate_scale and symmetric_scale:
        scale = _spread_ratio(xc, yc, w)
    elif estimate_scale:
        rotated = xc @ rotation.transpose(-1, -2)
        scale = (w * (rotated * yc).sum(-1)).sum(-1) / (w * (xc * xc).sum(-1)).sum(-1)
    else:
        scale = torch.ones(rotation.shape[:-2], dtype=torch.float64, device=xc.device)
    translation = mean_y - scale[..., None] * (rotation @ mean_x[..., None])[..., 0]
    return Similarity(scale.to(out_dtype), rotation.to(out_dtype), translation.to(out_dtype))


def _spread_ratio(xc: torch.Tensor, yc: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(...)`` Horn's symmetric scale ``sqrt(sum w |yc|^2 / sum w |xc|^2)`` of centred
    ``(..., N, 3)`` points with normalised weights ``(..., N)``."""
    return ((w * (yc * yc).sum(-1)).sum(-1) / (w * (xc * xc).sum(-1)).sum(-1)).sqrt()


def _check_support(x: torch.Tensor, w: torch.Tensor, total: torch.Tensor) -> None:
    """Raise unless every batch element has >= 3 weighted, non-collinear points."""
    with torch.no_grad():
        count = (w > 0).sum(-1)
        if bool((count < 3).any()):
            raise DegenerateInputError(
                f"umeyama needs at least 3 points with positive weight, got {int(count.min())}"
            )
        wn = w / total
        mean = (wn[..., None] * x).sum(-2, keepdim=True)
        xc = x - mean
        cov = (wn[..., None] * xc).transpose(-1, -2) @ xc
        eig = torch.linalg.eigvalsh(cov)  # ascending
        if bool((eig[..., 1] <= _COLLINEAR_RATIO * eig[..., 2].clamp(min=1e-300)).any()):
            raise DegenerateInputError(
                "umeyama needs at least 3 non-collinear source points; the weighted points "
                "are collinear or coincide"
            )
