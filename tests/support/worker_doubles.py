"""Estimators and functions for ``tests/test_workers.py`` that a spawned worker process can
import by name (pickle stores classes and functions by reference)."""

import os

import torch

from catpose.errors import DegenerateInputError, MissingFileError


class CentroidEstimator:
    """Stands in for a PoseEstimator: the points' centroid times ``factor``, refusing
    clouds of fewer than 8 points as the real one does; ``ballast`` float64 zeros make it
    as large to pickle as a real model (the demo's: ~6 MB)."""

    def __init__(self, factor: float, ballast: int = 0):
        self.factor = factor
        self.ballast = torch.zeros(ballast, dtype=torch.float64)  # bytes to pickle

    def estimate_points(self, observed: torch.Tensor, seed: int = 0):
        if observed.shape[0] < 8:
            raise DegenerateInputError(f"only {observed.shape[0]} valid points on the object")
        return observed.mean(0) * self.factor + seed, os.getpid()


def threads_and_pid() -> tuple[str | None, int, int]:
    """What a worker runs with: $CATPOSE_THREADS, torch's threads, its process id."""
    return os.environ.get("CATPOSE_THREADS"), torch.get_num_threads(), os.getpid()


def missing(path: str):
    raise MissingFileError(path, "gone")


def die():
    os._exit(3)  # the worker process ends without a word


def pause(seconds: float) -> int:
    """Its process id after ``seconds``: a task long enough for the other worker to take
    the next one."""
    import time

    time.sleep(seconds)
    return os.getpid()
