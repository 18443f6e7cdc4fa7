"""The NOCS per-image layout (writing catpose's synthetic frames; reading them back).

Per image ``NNNN``: ``NNNN_depth.png`` (uint16 mm), ``NNNN_depth.exr`` (float32 m),
``NNNN_mask.png`` (255 = background, instances 1-based), ``NNNN_coord.png`` (RGB =
255 * (x, y, 1 - z) of the NOCS coordinate in [0, 1]^3, the NOCS convention),
``NNNN_meta.txt`` (``inst_id cls_id model_id`` per line) and ``NNNN_gt.json``
(written last: its presence marks a complete frame).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from catpose.errors import CorruptFileError, MissingFileError
from catpose.io.atomic import atomic_write_text
from catpose.io.exr import write_depth_exr
from catpose.io.images import write_depth_png, write_png

__all__ = [
    "write_frame",
    "read_coord_png",
    "encode_coord",
    "decode_coord",
    "frame_complete",
    "read_gt",
]


def encode_coord(coord: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """NOCS coordinates ``(H, W, 3)`` in [0, 1] -> the uint8 RGB of ``coord.png``."""
    rgb = coord.astype(np.float64).copy()
    rgb[..., 2] = 1.0 - rgb[..., 2]
    out = np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    out[mask == 255] = 0
    return out


def decode_coord(rgb: np.ndarray) -> np.ndarray:
    """The inverse of :func:`encode_coord`: uint8 RGB -> coordinates in [0, 1]."""
    coord = rgb.astype(np.float64) / 255.0
    coord[..., 2] = 1.0 - coord[..., 2]
    return coord


def read_coord_png(path: str | os.PathLike) -> np.ndarray:
    """Read a ``coord.png`` into ``(H, W, 3)`` NOCS coordinates in [0, 1]."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        with Image.open(path) as img:
            rgb = np.asarray(img.convert("RGB"))
    except (UnidentifiedImageError, OSError) as exc:
        raise CorruptFileError(path, f"cannot read as PNG ({exc})") from exc
    return decode_coord(rgb)


def write_frame(
    folder: Path,
    name: str,
    depth: np.ndarray,
    mask: np.ndarray,
    coord: np.ndarray,
    meta: list[tuple[int, int, str]],
    gt: dict[str, Any],
) -> None:
    """Write one frame atomically, ``gt.json`` last."""
    write_depth_png(folder / f"{name}_depth.png", depth)
    write_depth_exr(folder / f"{name}_depth.exr", depth)
    write_png(folder / f"{name}_mask.png", mask.astype(np.uint8))
    write_png(folder / f"{name}_coord.png", encode_coord(coord, mask))
    atomic_write_text(folder / f"{name}_meta.txt", "".join(f"{i} {c} {m}\n" for i, c, m in meta))
    atomic_write_text(folder / f"{name}_gt.json", json.dumps(gt, indent=1) + "\n")


def frame_complete(folder: Path, name: str) -> bool:
    """Whether a frame was fully written (its ``gt.json`` exists)."""
    return (folder / f"{name}_gt.json").is_file()


def read_gt(path: str | os.PathLike) -> dict[str, Any]:
    """Read an ``NNNN_gt.json``."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorruptFileError(path, f"not valid JSON ({exc})") from exc
