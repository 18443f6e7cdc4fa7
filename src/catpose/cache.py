"""Bounded least-recently-used memory for results that depend only on their inputs.

Training reads the same crops, templates and meshes every epoch; what is computed from
them alone (neighbour lists, a frozen network's deformation, a loaded BVH) is kept here
by a key naming its inputs, and recomputed when it has been dropped. Keys of tensor
contents come from :func:`content_key`.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Generic, TypeVar

import torch

__all__ = ["BoundedCache", "content_key"]

V = TypeVar("V")


def content_key(tensor: torch.Tensor) -> tuple:
    """A key of a CPU tensor's shape, dtype and bytes (a 16-byte BLAKE2 digest)."""
    data = tensor.detach().contiguous()
    digest = hashlib.blake2b(data.numpy().tobytes(), digest_size=16).digest()
    return (tuple(data.shape), str(data.dtype), digest)


def _unit_weight(_value: object) -> int:
    """Every entry weighs 1 (a module-level function: a cache must stay picklable)."""
    return 1


class BoundedCache(Generic[V]):
    """A mapping that forgets its least recently used entries beyond ``capacity`` (the
    newest entry is kept even when it alone weighs more).

    Args:
        capacity: The most total weight kept.
        weight: An entry's weight (default 1: ``capacity`` counts entries).
    """

    def __init__(self, capacity: int, weight: Callable[[V], int] | None = None):
        self.capacity = int(capacity)
        self._weight = weight or _unit_weight
        self._entries: OrderedDict[Hashable, tuple[V, int]] = OrderedDict()
        self.total = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def get(self, key: Hashable) -> V | None:
        """The value of ``key`` (now the most recently used), or None."""
        found = self._entries.get(key)
        if found is None:
            return None
        self._entries.move_to_end(key)
        return found[0]

    def put(self, key: Hashable, value: V) -> None:
        """Keep ``value`` under ``key``, then drop the oldest entries beyond capacity."""
        if key in self._entries:
            self.total -= self._entries.pop(key)[1]
        weight = int(self._weight(value))
        self._entries[key] = (value, weight)
        self.total += weight
        while self.total > self.capacity and len(self._entries) > 1:
            _, (_, dropped) = self._entries.popitem(last=False)
            self.total -= dropped

    def clear(self) -> None:
        self._entries.clear()
        self.total = 0
