"""Batches: one category each, every crop once per epoch, seeded, split over ranks."""

import pytest

from catpose.errors import ConfigError
from catpose.train.batches import epoch_batches

CATS = ["mug"] * 7 + ["bowl"] * 5 + ["can"] * 4


def test_one_category_per_batch_and_every_crop_once():
    batches = epoch_batches(CATS, 3, seed=1, epoch=0)
    assert all(len({CATS[i] for i in b}) == 1 for b in batches)
    flat = sorted(i for b in batches for i in b)
    assert flat == list(range(len(CATS)))  # world size 1 drops nothing
    assert epoch_batches(CATS, 3, seed=1, epoch=0) == batches
    assert epoch_batches(CATS, 3, seed=1, epoch=1) != batches


def test_ranks_split_the_global_batches_of_a_single_process():
    single = epoch_batches(CATS, 4, seed=2, epoch=3)
    ranks = [epoch_batches(CATS, 4, seed=2, epoch=3, rank=r, world_size=2) for r in range(2)]
    trimmed = [b[: len(b) - len(b) % 2] for b in single]
    trimmed = [b for b in trimmed if b]
    assert len(ranks[0]) == len(ranks[1]) == len(trimmed)
    for b, r0, r1 in zip(trimmed, *ranks, strict=True):
        assert r0 + r1 == b and len(r0) == len(r1)
    with pytest.raises(ConfigError, match="multiple of the world size"):
        epoch_batches(CATS, 3, seed=0, epoch=0, world_size=2)
