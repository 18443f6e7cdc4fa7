"""Issue-15 diagnostic: how much of the template error do the object's *proportions* carry?

After a pose (the true one, or Ours+rc's), the template is stretched per object axis
(x/z tied for the solids of revolution bottle, bowl, can) and shifted to the observation:
point-to-point ICP between the observed points and the *visible* part of the stretched
template (rendered with the estimator's renderer each iteration; pairs both ways), each
iteration a closed-form per-axis affine fit (a slope and an offset per axis, a 0.1 % ridge
towards 1), then renormalised to the NOCS frame. Correspondences with the visible model
matter: fitted to the observed points alone (one-sided), cans and bottles grew to twice
their width (one-sided Chamfer does not penalise surface nobody sees).

Measured 2026-12-17 with this script (6 iterations; CD x1e-3, ratio to the template) on
the demo's 78 test instances: 3048413's demo model: template 3.79, DeformNet 3.71 (0.98),
proportions with Ours+rc's pose 3.26 (0.86: bottle 2.20, bowl 0.77, camera 0.87, can 0.68,
laptop 0.30, mug 0.94), with the true pose 3.60 (0.95: camera 1.19, bottle 2.33); the
earlier draw (5fd2273's model) with its rc pose 3.12 (0.82). On the demo-spec development
scenes (139, `--seed 3000000`), applied after Ours+rc inside the evaluation (earlier
draw): 2.81 -> 2.81 (1.00: can 1.22, laptop 0.84, mug 0.73), IoU50 87.0 -> 90.0, IoU75
57.7 -> 59.0, but 5°2cm 70.9 -> 60.8 (the box centre moves with the fit). Not adopted:
not better on both sets, and bottles get much worse (not diagnosed; thin necks that lose
depth pixels are one guess). The laptop's lid angle and the can's proportions are what
it reads well.

Usage: python scripts/diagnostics/proportions_fit.py --run RUN --data RUN/data/test
          [--n 78] [--iterations 6]
"""

import argparse
import collections

import numpy as np
import torch

from catpose.data.crops import ObjectCropDataset
from catpose.eval.shape_metrics import shape_chamfer
from catpose.geometry import Similarity, TriangleMesh
from catpose.pipeline import PoseEstimator
from catpose.shapes import template

REVOLVED = {"bottle", "bowl", "can"}

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--run", required=True)
p.add_argument("--data", required=True)
p.add_argument("--n", type=int, default=78)
p.add_argument("--iterations", type=int, default=6)
p.add_argument("--ridge", type=float, default=0.001)
a = p.parse_args()
torch.set_num_threads(2)
est = PoseEstimator.from_checkpoint(a.run, refine="rc")


def proportions(observed, pose, category, intrinsics):
    """The template stretched per axis to the observation, renormalised (V, 3)."""
    tpl = template(category)
    v, f = tpl.vertices.double(), tpl.faces
    o = pose.inverse().apply(observed)
    slope, offset = torch.ones(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    for _ in range(a.iterations):
        seen = est.visible_points(pose, TriangleMesh(v * slope + offset, f), observed, intrinsics)
        q = pose.inverse().apply(seen.double())
        d = torch.cdist(o, q)
        model = torch.cat([(q[d.argmin(1)] - offset) / slope, (q - offset) / slope])
        target = torch.cat([o, o[d.argmin(0)]])
        for axes in [[0, 2], [1]] if category in REVOLVED else [[0], [1], [2]]:
            x, y = model[:, axes], target[:, axes]
            xc, yc = x - x.mean(0), y - y.mean(0)
            ridge = a.ridge * len(x) * len(axes)
            k = ((xc * yc).sum() + ridge) / ((xc * xc).sum() + ridge)
            slope[axes], offset[axes] = k, y.mean(0) - k * x.mean(0)
    s = v * slope + offset
    lo, hi = s.amin(0), s.amax(0)
    return TriangleMesh((s - (lo + hi) / 2) / (hi - lo).norm(), f)


ds = ObjectCropDataset(a.data, num_points=est.config.data.num_points, ground_truth=True,
                       seed=0, support=True, pixels=True)  # fmt: skip
res = collections.defaultdict(lambda: collections.defaultdict(list))
for i in range(min(a.n, len(ds))):
    item = ds[i]
    c, truth = item["category"], item["ground_truth"]
    true_mesh = ds.truth_mesh(truth)
    obs = item["points"].double()
    e = est.estimate_points(
        obs, item["intrinsics"], c, seed=i, up=item["up"], pixels=item["pixels"]
    )
    r = res[c]
    r["template"].append(shape_chamfer(template(c), true_mesh, 2048, i))
    r["deformnet"].append(shape_chamfer(e.mesh, true_mesh, 2048, i))
    for name, pose in (
        ("true pose", Similarity.from_matrix(truth.sRT.double())),
        ("rc pose", e.similarity),
    ):
        fitted = proportions(obs, pose, c, item["intrinsics"])
        r[name].append(shape_chamfer(fitted, true_mesh, 2048, i))
cols = ["template", "deformnet", "true pose", "rc pose"]
print("category " + " ".join(f"{x:>10s}" for x in cols))
rows = []
for c in sorted(res):
    v = [np.mean(res[c][x]) for x in cols]
    rows.append(v)
    print(
        f"{c:8s} "
        + " ".join(f"{x:10.2f}" for x in v)
        + "  ratios "
        + " ".join(f"{x / v[0]:.2f}" for x in v[1:])
    )
m = np.mean(rows, 0)
print(
    "mean     "
    + " ".join(f"{x:10.2f}" for x in m)
    + "  ratios "
    + " ".join(f"{x / m[0]:.2f}" for x in m[1:])
)
