"""Figures: the NOCS AP curves (``mAP.png``) and 3D-box overlays on depth images."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from catpose.eval.nocs_metrics import (
    CM_THRESHOLDS,
    DEGREE_THRESHOLDS,
    IOU_THRESHOLDS,
    APCurves,
    box_corners,
)

__all__ = ["plot_ap_curves", "draw_boxes"]

_EDGES = [
    (0, 1),
    (0, 2),
    (1, 3),
    (2, 3),
    (4, 5),
    (4, 6),
    (5, 7),
    (6, 7),
    (0, 4),
    (1, 5),
    (2, 6),
    (3, 7),
]


def plot_ap_curves(curves: APCurves, path: Path, title: str = "") -> None:
    """Three panels (3D IoU, rotation, translation), one line per class plus the mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from catpose.io.atomic import atomic_path

    figure, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = (
        (curves.iou, 100 * IOU_THRESHOLDS, "3D IoU (%)"),
        (curves.rotation, DEGREE_THRESHOLDS, "rotation error (degrees)"),
        (curves.translation, CM_THRESHOLDS, "translation error (cm)"),
    )
    for axis, (series, x, label) in zip(axes, panels, strict=True):
        for category, values in series.items():
            axis.plot(x, values, label=category, linewidth=1.2)
        if series:
            axis.plot(x, np.mean(list(series.values()), axis=0), "k--", label="mean", linewidth=2)
        axis.set_xlabel(label)
        axis.set_ylim(0, 100)
        axis.grid(alpha=0.3)
    axes[0].set_ylabel("AP (%)")
    axes[-1].legend(fontsize=8, loc="lower right")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    with atomic_path(path) as tmp:
        figure.savefig(tmp, dpi=110, format="png")
    plt.close(figure)


def _project(points: np.ndarray, intrinsics) -> np.ndarray:
    z = np.maximum(points[:, 2], 1e-6)
    return np.stack(
        [
            intrinsics.fx * points[:, 0] / z + intrinsics.cx,
            intrinsics.fy * points[:, 1] / z + intrinsics.cy,
        ],
        1,
    )


def draw_boxes(
    depth: np.ndarray,
    boxes: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]],
    intrinsics,
    path: Path,
) -> None:
    """Draw boxes ``(sRT, extents, rgb)`` over a grey depth preview and save a PNG."""
    from PIL import Image, ImageDraw

    from catpose.io.atomic import atomic_path

    valid = depth > 0
    grey = np.zeros(depth.shape, np.uint8)
    if valid.any():
        lo, hi = np.percentile(depth[valid], [2, 98])
        grey[valid] = np.clip(255 - (depth[valid] - lo) / max(hi - lo, 1e-6) * 200, 30, 255).astype(
            np.uint8
        )
    image = Image.fromarray(np.stack([grey] * 3, -1))
    draw = ImageDraw.Draw(image)
    for srt, extents, colour in boxes:
        corners = (srt[:3, :3] @ box_corners(extents) + srt[:3, 3:4]).T
        if (corners[:, 2] <= 0).any():
            continue
        uv = _project(corners, intrinsics)
        for a, b in _EDGES:
            draw.line([tuple(uv[a]), tuple(uv[b])], fill=colour, width=1)
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
