"""Reading a user's depth image (EXR in metres, 16-bit PNG in millimetres) with checks.

The readers in :mod:`catpose.io.exr` and :mod:`catpose.io.nocs` only decode; this
module also refuses what would silently give wrong poses: the wrong pixel type, the
wrong units, NaN, infinite or negative values, and images without any depth.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from catpose.errors import DegenerateInputError, InputError

__all__ = ["MAX_DEPTH_M", "MIN_DEPTH_M", "read_depth_image", "check_depth_values"]

MAX_DEPTH_M = 20.0
"""Farthest plausible depth (m); beyond it the image is most likely in millimetres."""

MIN_DEPTH_M = 0.02
"""If every valid depth is below this (m), the image is most likely in metres stored as
integer millimetres (values 0, 1, 2) or otherwise mis-scaled."""


def check_depth_values(depth: np.ndarray, source: str | os.PathLike) -> np.ndarray:
    """Check an ``(H, W)`` depth map in metres (0 = no data); return it as float32.

    Raises:
        InputError: not 2D, NaN/infinite/negative values, or values that are in the
            wrong units (beyond :data:`MAX_DEPTH_M`, or all below :data:`MIN_DEPTH_M`).
        DegenerateInputError: no pixel has depth (all zero).
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"{source}: depth must be a single-channel image, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating) and not np.issubdtype(depth.dtype, np.integer):
        raise InputError(f"{source}: depth must be numeric, got {depth.dtype}")
    if not np.isfinite(depth).all():
        raise InputError(f"{source}: depth has NaN or infinite values (0 marks missing data)")
    if (depth < 0).any():
        raise InputError(f"{source}: depth has negative values (0 marks missing data)")
    valid = depth > 0
    if not valid.any():
        raise DegenerateInputError(f"{source}: depth is zero everywhere (no measurement)")
    if float(depth.max()) > MAX_DEPTH_M:
        raise InputError(
            f"{source}: depth reaches {float(depth.max()):.1f} m; depth must be in metres "
            f"(EXR) or millimetres (16-bit PNG) - is an EXR in millimetres?"
        )
    if float(depth[valid].max()) < MIN_DEPTH_M:
        raise InputError(
            f"{source}: every depth is below {MIN_DEPTH_M * 100:.0f} cm; a depth PNG must hold "
            f"millimetres - is it in metres?"
        )
    return depth.astype(np.float32)


def read_depth_image(path: str | os.PathLike) -> np.ndarray:
    """A checked ``(H, W)`` float32 depth map in metres from an EXR or a depth PNG.

    PNGs must be 16-bit single-channel (millimetres) or NOCS CAMERA25's 8-bit RGB
    encoding; an 8-bit grey or floating-point PNG is refused.

    Raises:
        MissingFileError, CorruptFileError: the file is missing or unreadable.
        InputError, DegenerateInputError: see :func:`check_depth_values`.
    """
    from catpose.io.exr import read_depth_exr
    from catpose.io.nocs import read_nocs_depth

    path = Path(path)
    if path.suffix.lower() == ".exr":
        return check_depth_values(read_depth_exr(path), path)
    return check_depth_values(read_nocs_depth(path), path)  # refuses 8-bit grey / float PNGs
