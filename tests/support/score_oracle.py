"""Brute-force oracle of the consistency score: the F-score of the inlier fractions from
the full distance matrix (no KD-tree)."""

import torch


def f_score_brute_force(visible: torch.Tensor, observed: torch.Tensor, radius: float) -> float:
    """F-score of the shares of ``observed`` within ``radius`` of ``visible`` and back."""
    distances = torch.cdist(observed.double(), visible.double())
    precision = float((distances.min(1).values <= radius).double().mean())
    recall = float((distances.min(0).values <= radius).double().mean())
    return 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
