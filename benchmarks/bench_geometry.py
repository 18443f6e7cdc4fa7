"""Speed and memory of the point-cloud primitives, as ratios to baselines run here.

Baselines: ``torch.cdist`` + ``min``/``topk`` on the full distance matrix (the fastest
plain-torch approach, but its memory grows with N*M), a Python loop of per-group
Umeyama fits for the batched solver, and for ICP (``icp_detailed``, its neighbours by
``pykdtree``) the same ICP with scipy's ``cKDTree`` in their place.

    .venv/bin/python benchmarks/bench_geometry.py
"""

from __future__ import annotations

import argparse
import importlib

import numpy as np
import torch
from scipy.spatial import cKDTree
from timing import best_time

from catpose.geometry import (
    Similarity,
    axis_angle_to_matrix,
    ball_query,
    chamfer_distance,
    farthest_point_sampling,
    icp_detailed,
    knn,
    umeyama,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    b, n, m = 8, 2048, 2048
    a = torch.rand(b, n, 3, generator=gen)
    c = torch.rand(b, m, 3, generator=gen)

    def cdist_chamfer():
        d = torch.cdist(a, c) ** 2
        return d.min(-1).values.mean(-1) + d.min(-2).values.mean(-1)

    def cdist_knn():
        return torch.cdist(a, c).topk(16, dim=-1, largest=False)

    rows = []
    base = best_time(cdist_chamfer, args.repeats)
    ours = best_time(lambda: chamfer_distance(a, c), args.repeats)
    rows.append((f"chamfer B={b} N=M={n}", ours, base, "cdist"))
    base = best_time(cdist_knn, args.repeats)
    ours = best_time(lambda: knn(a, c, 16), args.repeats)
    rows.append((f"knn k=16 B={b} N=M={n}", ours, base, "cdist+topk"))

    def numpy_fps():
        points = a.numpy()
        for cloud in points:
            chosen, nearest = [0], np.full(len(cloud), np.inf)
            for _ in range(511):
                nearest = np.minimum(nearest, ((cloud - cloud[chosen[-1]]) ** 2).sum(1))
                chosen.append(int(nearest.argmax()))

    base = best_time(numpy_fps, 1)
    ours = best_time(lambda: farthest_point_sampling(a, 512), args.repeats)
    rows.append((f"fps 512 of {n} B={b}", ours, base, "numpy loop"))
    centers = a[:, :512]

    def cdist_ball():
        d = torch.cdist(centers, a)
        index = torch.where(d < 0.1, torch.arange(n), n).sort(-1).values[..., :32]
        return torch.where(index == n, index[..., :1], index)

    base = best_time(cdist_ball, args.repeats)
    ours = best_time(lambda: ball_query(centers, a, 0.1, 32), args.repeats)
    rows.append((f"ball query 512x{n} k=32 B={b}", ours, base, "cdist+sort"))

    groups = 100  # the registration's test-time G; 40 points a group (train K_g)
    src = torch.rand(32, groups, 40, 3, generator=gen)
    dst = src + 0.01 * torch.rand(src.shape, generator=gen)

    def looped():
        for i in range(src.shape[0]):
            for g in range(groups):
                umeyama(src[i, g], dst[i, g])

    base = best_time(looped, 1)
    ours = best_time(lambda: umeyama(src, dst), args.repeats)
    rows.append((f"umeyama {32 * groups} groups of 40, batched", ours, base, "python loop"))

    # ICP as select runs it: ~900 visible model points, 512 observed ones, scaled, about
    # an axis; 60 iterations either way (tolerance 0)
    model = torch.rand(900, 3, generator=gen, dtype=torch.float64) - 0.5
    turn = Similarity(torch.tensor(1.05, dtype=torch.float64),
                      axis_angle_to_matrix(torch.tensor([0.0, 0.2, 0.0], dtype=torch.float64)),
                      torch.tensor([0.02, 0.0, 0.01], dtype=torch.float64))  # fmt: skip
    observed = turn.apply(model[model[:, 0] > -0.2][:512])
    up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    icp_module = importlib.import_module("catpose.geometry.icp")

    def run_icp():
        return icp_detailed(model, observed, estimate_scale=True, max_iterations=60,
                            tolerance=0.0, axis=up)  # fmt: skip

    ours = best_time(run_icp, args.repeats)
    kdtree = icp_module.KDTree
    icp_module.KDTree = cKDTree
    try:
        base = best_time(run_icp, args.repeats)
    finally:
        icp_module.KDTree = kdtree
    rows.append(("icp 60 it., 512 onto 900 points", ours, base, "scipy cKDTree"))

    print(f"threads={args.threads}; best of {args.repeats}")
    print(f"{'case':40s} {'ours ms':>9s} {'baseline ms':>12s} {'ratio':>7s}  baseline")
    for name, t_ours, t_base, label in rows:
        ratio = t_ours / t_base
        print(f"{name:40s} {1e3 * t_ours:9.2f} {1e3 * t_base:12.2f} {ratio:7.2f}  {label}")
    # Memory: our chunked kNN holds at most max_pairs distances; cdist holds B*N*M.
    big_n = 20000
    q = torch.rand(big_n, 3, generator=gen)
    print(
        f"memory: cdist of {big_n}x{big_n} needs {big_n * big_n * 4 / 2**20:.0f} MiB; "
        f"chunked knn holds <= {(1 << 22) * 4 / 2**20:.0f} MiB of distances "
        f"({best_time(lambda: knn(q, q, 1), 1) * 1e3:.0f} ms)"
    )


if __name__ == "__main__":
    main()
