"""Batches: one category each, full, every crop at most once per epoch, seeded, split over
ranks exactly as one process sees them."""

import pytest

from catpose.errors import ConfigError
from catpose.train.batches import epoch_batches

CATS = ["mug"] * 7 + ["bowl"] * 5 + ["can"] * 4


def test_one_category_per_batch_and_every_crop_once():
    batches = epoch_batches(CATS, 3, seed=1, epoch=0)
    assert all(len({CATS[i] for i in b}) == 1 for b in batches)
    assert all(len(b) == 3 for b in batches)
    flat = [i for b in batches for i in b]
    assert len(flat) == len(set(flat)) == 2 * 3 + 1 * 3 + 1 * 3  # 7, 5, 4 crops: 1+2+1 left
    assert epoch_batches(["mug"] * 2, 3, seed=1, epoch=0) == []
    assert epoch_batches(CATS, 3, seed=1, epoch=0) == batches
    assert epoch_batches(CATS, 3, seed=1, epoch=1) != batches


def test_ranks_split_the_global_batches_of_a_single_process():
    single = epoch_batches(CATS, 4, seed=2, epoch=3)
    ranks = [epoch_batches(CATS, 4, seed=2, epoch=3, rank=r, world_size=2) for r in range(2)]
    assert len(ranks[0]) == len(ranks[1]) == len(single) == 1 + 1 + 1  # 7, 5, 4 crops
    for b, r0, r1 in zip(single, *ranks, strict=True):
        assert r0 + r1 == b and len(r0) == len(r1)
    with pytest.raises(ConfigError, match="multiple of the world size"):
        epoch_batches(CATS, 3, seed=0, epoch=0, world_size=2)


def test_every_crop_is_used_over_epochs():
    """The left-out remainder changes with the shuffle: over epochs nothing is starved."""
    used = {i for e in range(20) for b in epoch_batches(CATS, 3, seed=0, epoch=e) for i in b}
    assert used == set(range(len(CATS)))
