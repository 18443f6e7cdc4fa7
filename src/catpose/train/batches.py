"""Category-homogeneous batches, split over distributed ranks, in a seeded order.

Every batch holds crops of one category (they share the template mesh). The order of
epoch ``e`` depends only on ``(seed, e)``: crops are shuffled within their category,
cut into global batches, and the batches shuffled. A global batch is split into equal
contiguous slices, one per rank, so ``W`` processes with per-rank batch ``b`` see
exactly the crops one process sees with batch ``W * b``. A category's last, incomplete
batch is left out of the epoch, whatever ``W`` (a remainder cut to a multiple of ``W``
would make ``W`` processes train on other crops than one process); the shuffle changes
which crops those are from epoch to epoch, so every crop is used.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from catpose.errors import ConfigError

__all__ = ["epoch_batches", "collate_crops"]


def epoch_batches(
    categories: Sequence[str],
    batch_size: int,
    seed: int,
    epoch: int,
    rank: int = 0,
    world_size: int = 1,
) -> list[list[int]]:
    """This rank's batches (lists of dataset indices) for one epoch.

    Args:
        categories: The category of every dataset item.
        batch_size: Global batch size (a multiple of ``world_size``).
        seed: Run seed.
        epoch: Epoch number.
        rank: This process's rank.
        world_size: Number of processes.
    """
    if batch_size < 1 or batch_size % world_size:
        raise ConfigError(
            f"data.batch_size={batch_size} must be a positive multiple of the world size {world_size}"
        )
    generator = torch.Generator().manual_seed(int(seed) * 1_000_003 + int(epoch))
    batches: list[list[int]] = []
    for category in sorted(set(categories)):
        members = [i for i, c in enumerate(categories) if c == category]
        order = [members[i] for i in torch.randperm(len(members), generator=generator).tolist()]
        for start in range(0, len(order) - batch_size + 1, batch_size):
            batches.append(order[start : start + batch_size])
    shuffled = [batches[i] for i in torch.randperm(len(batches), generator=generator).tolist()]
    share = batch_size // world_size
    return [batch[rank * share : (rank + 1) * share] for batch in shuffled]


def collate_crops(items: list[dict], indices: list[int] | None = None) -> dict:
    """Stack crops of one category. Ground truth is left out on purpose: the training
    path never carries it.

    Returns:
        ``points (B, N, 3)``, ``category``, ``template_vertices (V, 3)``,
        ``template_faces (F, 3)``, ``coarse`` (list of ``(M_i, 3)`` or None),
        ``intrinsics`` (list), ``frames``, ``instance_ids`` and ``indices`` (the dataset
        indices: per-item random streams are keyed on them, so an item's draws do not
        depend on the batch it is in).
    """
    category = items[0]["category"]
    if any(item["category"] != category for item in items):
        raise ConfigError("a batch mixes categories")  # pragma: no cover - sampler guarantees it
    return {
        "points": torch.stack([item["points"] for item in items]),
        "category": category,
        "template_vertices": items[0]["template_vertices"],
        "template_faces": items[0]["template_faces"],
        "coarse": [item["coarse"] for item in items],
        "intrinsics": [item["intrinsics"] for item in items],
        "frames": [item["frame"] for item in items],
        "instance_ids": [item["instance_id"] for item in items],
        "indices": list(range(len(items))) if indices is None else list(indices),
    }
