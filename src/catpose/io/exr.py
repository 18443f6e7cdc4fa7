"""Float32 depth images as OpenEXR (single ``Z`` channel, metres)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from catpose.errors import CorruptFileError, InputError, MissingFileError
from catpose.io.atomic import atomic_path

__all__ = ["write_depth_exr", "read_depth_exr"]


def write_depth_exr(path: str | os.PathLike, depth: np.ndarray) -> Path:
    """Write an ``(H, W)`` depth map (metres) to a ZIP-compressed EXR, atomically."""
    import OpenEXR

    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"depth must be a 2D (H, W) array, got shape {depth.shape}")
    data = np.ascontiguousarray(depth, dtype=np.float32)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        OpenEXR.File(header, {"Z": data}).write(str(tmp))
    return Path(path)


def read_depth_exr(path: str | os.PathLike, channel: str = "Z") -> np.ndarray:
    """Read an ``(H, W)`` float32 depth map from an EXR file.

    Raises:
        MissingFileError / CorruptFileError: missing, unreadable or without ``channel``.
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        channels = OpenEXR.File(str(path)).channels()
    except Exception as exc:  # noqa: BLE001
        raise CorruptFileError(path, f"cannot read as OpenEXR ({exc})") from exc
    if channel not in channels:
        raise CorruptFileError(path, f"has no {channel!r} channel (has {', '.join(channels)})")
    pixels = np.asarray(channels[channel].pixels)
    if pixels.ndim != 2:
        raise CorruptFileError(path, f"channel {channel!r} is not a single-channel image")
    return pixels.astype(np.float32)
