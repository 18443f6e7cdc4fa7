"""Depth PNGs (uint16 millimetres, NOCS/BOP style) and preview images."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from catpose.errors import CorruptFileError, InputError, MissingFileError
from catpose.io.atomic import atomic_path

__all__ = ["write_depth_png", "read_depth_png", "write_depth_preview", "write_png", "read_png"]

_MAX_MM = np.iinfo(np.uint16).max


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write a uint8 (H, W) / (H, W, 3) or uint16 (H, W) array as PNG, atomically."""
    from PIL import Image

    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise InputError(f"PNG images must be uint8 or uint16, got {image.dtype}")
    with atomic_path(path) as tmp:
        Image.fromarray(image).save(tmp, format="PNG")
    return Path(path)


def read_png(path: str | os.PathLike) -> np.ndarray:
    """The pixel array of an image file, with catpose errors naming the path."""
    from PIL import Image

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        with Image.open(path) as img:
            return np.asarray(img)
    except Exception as exc:  # noqa: BLE001 - Pillow raises many kinds for damaged files
        raise CorruptFileError(path, f"cannot read as PNG ({exc})") from exc


def write_depth_png(path: str | os.PathLike, depth_m: np.ndarray) -> Path:
    """Write z-depth in metres as a 16-bit PNG in millimetres (rounded; 0 = empty).

    Raises:
        InputError: not 2D, NaN/negative values, or depth beyond 65.535 m.
    """
    depth_m = np.asarray(depth_m, dtype=np.float64)
    if depth_m.ndim != 2:
        raise InputError(f"depth must be a 2D (H, W) array, got shape {depth_m.shape}")
    if not np.isfinite(depth_m).all() or (depth_m < 0).any():
        raise InputError("depth must be finite and non-negative (metres, 0 = empty)")
    mm = np.rint(depth_m * 1000.0)
    if mm.max(initial=0) > _MAX_MM:
        raise InputError(f"depth beyond {_MAX_MM / 1000} m does not fit a 16-bit PNG in mm")
    return write_png(path, mm.astype(np.uint16))


def read_depth_png(path: str | os.PathLike, depth_scale_mm: float = 1.0) -> np.ndarray:
    """Read a single-channel 16-bit depth PNG into float32 metres.

    Args:
        path: The PNG file.
        depth_scale_mm: Millimetres per PNG unit (BOP's ``depth_scale``; 1 for NOCS).
    """
    array = read_png(path)
    if array.ndim != 2 or array.dtype not in (np.uint16, np.int32, np.uint8):
        raise CorruptFileError(
            path, f"not a single-channel 16-bit depth PNG (shape {array.shape}, {array.dtype})"
        )
    return (array.astype(np.float64) * depth_scale_mm / 1000.0).astype(np.float32)


def write_depth_preview(path: str | os.PathLike, depth_m: np.ndarray) -> Path:
    """Write a viewable 8-bit PNG of a depth map: near = bright, empty = black."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    valid = depth_m > 0
    image = np.zeros(depth_m.shape, dtype=np.uint8)
    if valid.any():
        lo, hi = depth_m[valid].min(), depth_m[valid].max()
        span = max(hi - lo, 1e-9)
        image[valid] = np.rint(255 - 200 * (depth_m[valid] - lo) / span).astype(np.uint8)
    return write_png(path, image)
