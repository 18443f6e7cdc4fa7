"""ROC AUC against brute-force pair counting and hand-worked cases."""

import itertools

import numpy as np
import pytest

from catpose.errors import InputError
from catpose.eval.ranking import roc_auc


def _pairs(scores, correct):
    """Fraction of (right, wrong) pairs ordered right above wrong, ties one half."""
    wins = 0.0
    pos = [s for s, c in zip(scores, correct, strict=True) if c]
    neg = [s for s, c in zip(scores, correct, strict=True) if not c]
    for p, n in itertools.product(pos, neg):
        wins += 1.0 if p > n else 0.5 if p == n else 0.0
    return wins / (len(pos) * len(neg))


def test_hand_worked_cases():
    assert roc_auc([0.9, 0.8, 0.2, 0.1], [1, 1, 0, 0]) == 1.0
    assert roc_auc([0.1, 0.2, 0.8, 0.9], [1, 1, 0, 0]) == 0.0
    assert roc_auc([0.5, 0.5, 0.5], [1, 0, 0]) == 0.5
    # one of the four pairs misordered
    assert roc_auc([0.9, 0.3, 0.4, 0.1], [1, 1, 0, 0]) == 0.75


def test_matches_brute_force_pair_counting_with_ties():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(2, 40))
        scores = np.round(rng.uniform(size=n), 1)  # many ties
        correct = rng.uniform(size=n) < 0.4
        if correct.all() or not correct.any():
            continue
        assert roc_auc(scores, correct) == pytest.approx(_pairs(scores, correct))


def test_one_class_only_is_nan_and_bad_input_is_named():
    assert np.isnan(roc_auc([0.1, 0.2], [True, True]))
    with pytest.raises(InputError, match="labels"):
        roc_auc([0.1, 0.2], [True])
    with pytest.raises(InputError, match="finite"):
        roc_auc([0.1, float("nan")], [True, False])
