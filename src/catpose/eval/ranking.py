"""Does a confidence score rank right predictions above wrong ones? ROC AUC."""

from __future__ import annotations

import numpy as np
from scipy.stats import rankdata

from catpose.errors import InputError

__all__ = ["roc_auc"]


def roc_auc(scores, correct) -> float:
    """Area under the ROC curve of ``scores`` for the labels ``correct``.

    The probability that a random correct prediction scores higher than a random wrong
    one, ties counting one half (the Mann-Whitney statistic). 0.5 is chance, 1 a perfect
    ranking.

    Args:
        scores: ``(N,)`` confidences.
        correct: ``(N,)`` booleans.

    Returns:
        The AUC, or NaN when every prediction is right or every one is wrong.

    Raises:
        InputError: lengths differ, or a score is not finite.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(correct, dtype=bool).reshape(-1)
    if s.shape != y.shape:
        raise InputError(f"{s.size} scores but {y.size} labels")
    if not np.isfinite(s).all():
        raise InputError("scores must be finite")
    positives, negatives = int(y.sum()), int((~y).sum())
    if positives == 0 or negatives == 0:
        return float("nan")
    ranks = rankdata(s)  # ties get their mean rank
    return float((ranks[y].sum() - positives * (positives + 1) / 2) / (positives * negatives))
