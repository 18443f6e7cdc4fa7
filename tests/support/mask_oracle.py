"""An instance's valid mask pixels read with PIL from a ``catpose synth`` frame's mask PNG
and millimetre depth PNG (independent of catpose's readers)."""

from pathlib import Path

import numpy as np
from PIL import Image


def valid_mask_pixels(folder: Path, frame: str, instance_id: int):
    """``(rows, cols, depth_mm)``: the row-major pixels of ``instance_id``'s mask that have
    depth, and the frame's ``(H, W)`` uint16 depth in millimetres."""
    mask = np.asarray(Image.open(Path(folder) / f"{frame}_mask.png"))
    depth_mm = np.asarray(Image.open(Path(folder) / f"{frame}_depth.png"))
    rows, cols = np.nonzero((mask == instance_id) & (depth_mm > 0))
    return rows, cols, depth_mm
