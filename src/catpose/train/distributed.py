"""Distributed data parallel set-up: ``torchrun --nproc_per_node=N -m catpose.cli train``.

Ranks find each other through torchrun's environment (``RANK``, ``WORLD_SIZE``,
``MASTER_ADDR``...). Backend: ``nccl`` when CUDA is present, else ``gloo``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

__all__ = ["DistributedContext", "init_distributed"]


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in the run.

    Attributes:
        rank: Global rank (0 logs and checkpoints).
        world_size: Number of processes.
        device: Where torch runs.
    """

    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def barrier(self) -> None:
        if self.distributed:
            torch.distributed.barrier()

    def all_reduce_mean(self, value: float) -> float:
        """The mean of a scalar over ranks."""
        if not self.distributed:
            return value
        tensor = torch.tensor([value], dtype=torch.float64)
        torch.distributed.all_reduce(tensor)
        return float(tensor) / self.world_size


def init_distributed() -> DistributedContext:
    """Join the torchrun process group when launched by torchrun, else run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    cuda = torch.cuda.is_available()
    if world <= 1:
        return DistributedContext(0, 1, torch.device("cuda") if cuda else torch.device("cpu"))
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if cuda else "gloo")
    rank = torch.distributed.get_rank()
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    return DistributedContext(rank, torch.distributed.get_world_size(), device)
