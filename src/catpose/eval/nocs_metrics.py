"""NOCS pose metrics (REFERENCE, "NOCS evaluation").

Rotation error: for categories symmetric about +y (bottle, bowl, can; mug when its
handle is not visible) the angle between the two rotated y axes, otherwise the
geodesic angle; the scale is removed from an sRT block by dividing by cbrt(det).
Translation error: ``100 * |t1 - t2|`` in cm.
"""

from __future__ import annotations

import numpy as np

from catpose.errors import InputError
from catpose.shapes import category_info

__all__ = ["is_symmetric", "rotation_translation_error"]


def is_symmetric(category: str | int, handle_visible: bool = True) -> bool:
    """Whether the evaluation treats the instance as symmetric about +y."""
    info = category_info(category)
    if info.name == "mug":
        return not handle_visible
    return bool(info.symmetric)


def _rotation(srt: np.ndarray, name: str) -> np.ndarray:
    srt = np.asarray(srt, dtype=np.float64)
    if srt.shape != (4, 4) or not np.isfinite(srt).all():
        raise InputError(f"{name} must be a finite 4x4 sRT matrix, got shape {srt.shape}")
    det = np.linalg.det(srt[:3, :3])
    if det <= 0:
        raise InputError(f"{name}: the 3x3 block has non-positive determinant")
    return srt[:3, :3] / np.cbrt(det)


def rotation_translation_error(
    srt_1: np.ndarray, srt_2: np.ndarray, category: str | int, handle_visible: bool = True
) -> tuple[float, float]:
    """Rotation error (degrees) and translation error (cm) between two 4x4 sRT matrices.

    Args:
        srt_1: Prediction (object -> camera, metres; 3x3 block ``s R``).
        srt_2: Ground truth.
        category: Name or NOCS id.
        handle_visible: For mugs: visible handle -> not symmetric.

    Returns:
        ``(degrees, centimetres)``.
    """
    r1, r2 = _rotation(srt_1, "srt_1"), _rotation(srt_2, "srt_2")
    if is_symmetric(category, handle_visible):
        y = np.array([0.0, 1.0, 0.0])
        a, b = r1 @ y, r2 @ y
        cosine = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    else:
        cosine = (np.trace(r1 @ r2.T) - 1.0) / 2.0
    degrees = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
    centimetres = float(100.0 * np.linalg.norm(np.asarray(srt_1)[:3, 3] - np.asarray(srt_2)[:3, 3]))
    return degrees, centimetres
