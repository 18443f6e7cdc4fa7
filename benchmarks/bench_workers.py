"""Throughput of estimating in worker processes against one process, on a trained model.

One estimate (render-and-compare's Adam steps above all) is a chain of small torch and
Dr.Jit operations whose cost is per-operation overhead in one Python thread: a second
thread speeds one estimate up by ~10 %. This script evaluates the same instances with a
method (default ``ours+rc``) in this process (Dr.Jit and torch at ``--threads``) and in
``--workers`` worker processes of one thread each (``catpose.eval.evaluate(workers=)``,
:class:`catpose.workers.EstimatorWorkers`), alternately ``--rounds`` times, and prints
each pass's seconds per object as ``report.md`` counts them (one process: each
estimate's own time; workers: the chunks' wall time over their objects) and the ratio of
the best pooled pass to the best single-process pass; the poses must be the same
(checked, to :data:`TOLERANCE`). The workers' start (spawning and loading the model, once per
pool) is timed apart.

    .venv/bin/python benchmarks/bench_workers.py --model runs/demo \
        [--data runs/demo/data/test] [--method ours+rc] [--workers 2] [--rounds 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

TOLERANCE = 1e-9
"""Largest difference of a pose matrix entry between passes: the sums of Dr.Jit's and
torch's threads can round differently (~1e-17 seen in one of 78 poses), nothing more."""


def _pass(data: Path, model: Path, method: str, items: int, workers: int):
    from catpose.eval.evaluate import evaluate

    start = time.perf_counter()
    evaluation = evaluate(data, model, (method,), max_items=items, progress=False, workers=workers)
    return time.perf_counter() - start, evaluation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=Path("runs/demo"), help="training run")
    parser.add_argument("--data", type=Path, help="labelled folder (default MODEL/data/test)")
    parser.add_argument("--method", default="ours+rc", help="an evaluation method (ours+rc)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (2)")
    parser.add_argument("--threads", type=int, default=2, help="this process's threads (2)")
    parser.add_argument("--items", type=int, default=0, help="instances (0: all)")
    parser.add_argument("--rounds", type=int, default=2, help="alternated passes of each (2)")
    args = parser.parse_args()
    data = args.data or args.model / "data" / "test"

    from catpose import backend
    from catpose.pipeline import PoseEstimator
    from catpose.workers import EstimatorWorkers

    backend.init(threads=args.threads)
    estimator = PoseEstimator.from_checkpoint(args.model)
    start = time.perf_counter()
    with EstimatorWorkers({"model": estimator}, processes=args.workers):
        print(
            f"the workers' start (spawn, imports, the model): {time.perf_counter() - start:.1f} s"
        )
    single, pooled, reference = [], [], None
    for _ in range(args.rounds):
        for workers, times in ((1, single), (args.workers, pooled)):
            seconds, evaluation = _pass(data, args.model, args.method, args.items, workers)
            detections = evaluation.methods[args.method].detections
            count = len(evaluation.truths)
            poses = [d.srt for d in detections]
            if reference is None:
                reference = poses
            elif len(poses) != len(reference):
                raise SystemExit("the passes estimated different numbers of objects")
            else:
                gap = max(float(np.abs(a - b).max()) for a, b in zip(poses, reference, strict=True))
                if gap > TOLERANCE:
                    raise SystemExit(f"the poses differ from the first pass's by {gap:.2e}")
            per_object = float(np.mean(evaluation.methods[args.method].seconds))
            times.append(per_object)
            label = "one process" if workers == 1 else f"{workers} workers"
            print(
                f"{label:>12}: {per_object:.3f} s/object as the report counts it, {count} "
                f"objects (the pass: {seconds:.1f} s with loading, the workers' start, metrics)"
            )
    print(
        f"best {args.workers} workers / best one process: "
        f"{min(pooled):.3f} / {min(single):.3f} s/object = {min(pooled) / min(single):.2f}x "
        f"the time ({min(single) / min(pooled):.2f}x the throughput)"
    )


if __name__ == "__main__":
    main()
