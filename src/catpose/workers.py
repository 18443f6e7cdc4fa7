"""Worker processes that estimate several instances at once, one per core.

One estimate is a chain of small torch and Dr.Jit operations (render-and-compare's
~23 Adam steps of ~10 ms on a 64x64 crop): its cost is per-operation overhead in one
Python thread, so a second CPU thread speeds it up by ~10 % and two estimators in two
Python threads not at all (the GIL). Two processes, each with one thread, run two
instances side by side: on 2 cores the throughput is ~1.7x one process's
(``benchmarks/bench_workers.py``). :class:`EstimatorWorkers` holds such processes, each
with its own copy of the estimators it was given (loaded once, when the workers start),
and hands them instances; :meth:`catpose.pipeline.PoseEstimator.estimate_frame` and
``catpose eval --workers`` use it.

The workers are spawned (not forked: Dr.Jit's and Embree's thread pools do not survive a
fork) and take a few seconds to start (~2 s with the demo model); start them once and
reuse them. Spawning re-imports the script that starts them as ``__mp_main__``, so a
script must start them under ``if __name__ == "__main__":`` (else each worker runs the
script again and dies starting workers of its own: a :class:`~catpose.errors.BackendError`
in the parent; Python's multiprocessing rule). Each estimate in a worker
is the one the parent would compute, the same code and seeds: on the demo's 78 test
instances the poses were the same to ~1e-17 (the rounding of thread-parallel sums,
``tests/eval/test_eval_cli.py``).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import tempfile
import time
import weakref
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, NamedTuple

from catpose.errors import BackendError, CatposeError, ConfigError

__all__ = ["EstimatorWorkers", "Outcome", "run_timed"]


class Outcome(NamedTuple):
    """One task's result.

    Attributes:
        value: What the task returned (None when it raised).
        error: The :class:`~catpose.errors.CatposeError` it raised (e.g. too few points),
            or None.
        seconds: Its time in the process that ran it.
    """

    value: Any
    error: CatposeError | None
    seconds: float


def run_timed(function: Callable[..., Any], kwargs: Mapping[str, Any]) -> Outcome:
    """``function(**kwargs)`` timed, a :class:`~catpose.errors.CatposeError` caught."""
    start = time.perf_counter()
    try:
        value = function(**kwargs)
    except CatposeError as exc:
        return Outcome(None, exc, time.perf_counter() - start)
    return Outcome(value, None, time.perf_counter() - start)


_ESTIMATORS: dict[str, Any] = {}  # a worker's own estimators, by name


def _start_worker(payload: str, threads: int) -> None:
    os.environ["CATPOSE_THREADS"] = str(threads)  # read when the backend starts
    import torch

    torch.set_num_threads(threads)
    with open(payload, "rb") as file:
        _ESTIMATORS.update(pickle.load(file))


def _estimate(name: str, kwargs: Mapping[str, Any]) -> Outcome:
    return run_timed(_ESTIMATORS[name].estimate_points, kwargs)


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _ready(seconds: float) -> int:
    time.sleep(seconds)  # hold this worker so that the next task starts another
    return os.getpid()


class EstimatorWorkers:
    """A pool of worker processes holding copies of named estimators.

    Args:
        estimators: Name -> :class:`~catpose.pipeline.PoseEstimator` (or anything with an
            ``estimate_points`` method that pickles); each worker gets a copy.
        processes: Worker processes (at least 1; one per core is the useful number).
        threads: Dr.Jit and torch threads in each worker (default 1).

    Use it as a context manager, or call :meth:`close`. The workers are started (and
    the estimators loaded) by the constructor, so that no later timing includes it.

    Raises:
        ConfigError: ``processes`` or ``threads`` below 1, no estimators.
        BackendError: a worker could not start.
    """

    def __init__(self, estimators: Mapping[str, Any], processes: int = 2, threads: int = 1) -> None:
        if int(processes) < 1:
            raise ConfigError(f"processes must be at least 1, got {processes}")
        if int(threads) < 1:
            raise ConfigError(f"threads must be at least 1, got {threads}")
        if not estimators:
            raise ConfigError("EstimatorWorkers needs at least one estimator")
        self.processes, self.threads = int(processes), int(threads)
        self._names = {id(estimator): name for name, estimator in estimators.items()}
        # The estimators reach the workers through a file, not the spawn pipe: a worker
        # that dies before reading megabytes from that pipe would leave this process
        # blocked writing them (the parent holds the pipe's other end until then).
        handle, self._payload = tempfile.mkstemp(prefix="catpose-workers-", suffix=".pkl")
        self._remove_payload = weakref.finalize(self, _remove, self._payload)
        with os.fdopen(handle, "wb") as file:
            pickle.dump(dict(estimators), file)
        self._pool = ProcessPoolExecutor(
            self.processes,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_worker,
            initargs=(self._payload, self.threads),
        )
        # spawn every worker now: each start task holds its worker until all are up
        try:
            self._wait([self._pool.submit(_ready, 0.5) for _ in range(self.processes)])
        except BaseException:  # a worker died, or this process may not spawn: clean up
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._remove_payload()
            raise

    def name_of(self, estimator: Any) -> str:
        """The name the workers hold ``estimator`` under.

        Raises:
            ConfigError: the workers were not given this estimator.
        """
        try:
            return self._names[id(estimator)]
        except KeyError:
            raise ConfigError(
                "these workers do not hold this estimator: give it to EstimatorWorkers"
            ) from None

    def estimate(self, name: str, tasks: Sequence[Mapping[str, Any]]) -> list[Outcome]:
        """``estimate_points(**task)`` of estimator ``name`` for every task, in order.

        Raises:
            ConfigError: an unknown ``name``.
            BackendError: a worker died.
        """
        if name not in self._names.values():
            known = ", ".join(sorted(self._names.values()))
            raise ConfigError(f"no estimator named {name!r} in these workers (have: {known})")
        return self._wait([self._pool.submit(_estimate, name, task) for task in tasks])

    def map(
        self, function: Callable[..., Any], tasks: Sequence[Mapping[str, Any]]
    ) -> list[Outcome]:
        """``function(**task)`` for every task, in order (``function`` importable by name
        from a module, as :mod:`pickle` needs).

        Raises:
            BackendError: a worker died.
        """
        return self._wait([self._pool.submit(run_timed, function, task) for task in tasks])

    @staticmethod
    def _wait(futures: list) -> list:
        try:
            return [future.result() for future in futures]
        except BrokenProcessPool as exc:
            raise BackendError(
                f"a catpose worker process died ({exc}); a script must start the workers "
                f'under `if __name__ == "__main__":`; run without workers to see an '
                f"estimate's own error"
            ) from None

    def close(self) -> None:
        """Stop the workers."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._remove_payload()

    def __enter__(self) -> EstimatorWorkers:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
