"""ADD and ADD-S with their AUC (PoseCNN / PVN3D / FFB6D convention).

ADD = mean_x |(R_p x + t_p) - (R_g x + t_g)|; ADD-S = mean over ground-truth points of
the distance to the nearest predicted point. AUC of accuracy against a threshold
swept from 0 to 0.1 m (absolute), x100; all instances pooled.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from catpose.errors import InputError

__all__ = ["add", "add_s", "auc"]


def _transform(points: np.ndarray, srt: np.ndarray) -> np.ndarray:
    srt = np.asarray(srt, dtype=np.float64)
    if srt.shape != (4, 4):
        raise InputError(f"sRT must be 4x4, got {srt.shape}")
    return points @ srt[:3, :3].T + srt[:3, 3]


def add(points: np.ndarray, predicted_srt: np.ndarray, true_srt: np.ndarray) -> float:
    """ADD in metres for object-frame ``(N, 3)`` model points."""
    p = np.asarray(points, dtype=np.float64)
    return float(
        np.linalg.norm(_transform(p, predicted_srt) - _transform(p, true_srt), axis=1).mean()
    )


def add_s(points: np.ndarray, predicted_srt: np.ndarray, true_srt: np.ndarray) -> float:
    """ADD-S in metres: each ground-truth-posed point to its nearest predicted point."""
    p = np.asarray(points, dtype=np.float64)
    predicted = _transform(p, predicted_srt)
    distances, _ = cKDTree(predicted).query(_transform(p, true_srt))
    return float(distances.mean())


def auc(distances, max_threshold: float = 0.1, steps: int = 1000) -> float:
    """Area under the accuracy-vs-threshold curve on ``[0, max_threshold]``, x100.

    Accuracy at threshold ``d`` is the fraction of ``distances`` below ``d``; the area is
    normalised by ``max_threshold`` (1 = every error is 0).
    """
    d = np.asarray(distances, dtype=np.float64).reshape(-1)
    if d.size == 0:
        return 0.0
    thresholds = np.linspace(0.0, max_threshold, steps + 1)
    accuracy = (d[None, :] <= thresholds[:, None]).mean(axis=1)
    return float(100.0 * np.trapezoid(accuracy, thresholds) / max_threshold)
