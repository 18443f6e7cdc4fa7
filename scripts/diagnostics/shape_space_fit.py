"""Issue-15 diagnostic: a linear shape space learnt label-free from the coarse clouds, fitted
at test time to the single observed view. How much of the template error can a fit to
the *partial* observation remove, with the true pose and with the estimated one?

1. Every training instance's coarse cloud is fitted by free per-vertex offsets of its
   category template (stage 1's loss: 3 CD + 0.1 Lap + 0.01 NC, Adam, batched per
   category); PCA of the offsets gives the mean offset and K modes scaled by their
   standard deviations (cached in --offsets).
2. Each test instance's observed points are taken into the object frame by the true pose
   (``gt``) or the model's Ours+ICP pose (``est``) and the K coefficients fitted by
   Adam to the one-sided Chamfer (observed -> surface samples) + prior * |c|^2
   (``est_pcapose`` also frees a similarity correction).
3. CD x1e-3 to the true mesh per category: template, DeformNet, each fit.

Measured 2026-12-16 with this script (demo model of b3517d2, 40 of its 78 held-out test
instances, K=8, 200 fit steps, 100 test steps, prior 1e-4), CD x1e-3 and ratio to the
template: template 3.36, DeformNet 3.39 (1.01), gt_pca 1.62 (**0.48**: laptop 0.13, bowl
0.31, bottle 0.58, camera 0.51, can 0.71, mug 0.93), est_pca 3.77 (1.12), est_pcapose 5.32
(1.58). The shape space halves the error with the true pose, not with ours.

With the self-trained demo model of 7736163 (same data and training fits; Ours+ICP
10deg5cm 46.8 -> 54.3): est_pca 3.14 (**0.94**: bowl 0.77, laptop 0.72, bottle 0.84,
camera 0.88, can 1.41, mug 1.03), est_pcapose 5.35 (1.59); ``est_gated`` (the fit only
where the pose's consistency score is >= 0.7, DeformNet elsewhere; fitted shares bottle
0.58, bowl 1.00, camera 0.33, can 0.75, laptop 0.44, mug 0.22) 3.25 (0.97). Better poses
move the fit towards the true-pose bound; the score gate does not help.

Usage: python scripts/diagnostics/shape_space_fit.py --train RUN/data/train --test RUN/data/test
          --run RUN --offsets /tmp/offsets.npz [--k 8] [--n 40] [--fit-steps 200]
"""

import argparse
import collections
import time
from pathlib import Path

import numpy as np
import torch
from coarse_fits import fit_template_offsets

from catpose.data.crops import ObjectCropDataset
from catpose.eval.shape_metrics import shape_chamfer
from catpose.geometry import (
    Similarity,
    TriangleMesh,
    axis_angle_to_matrix,
    nearest_neighbors,
    sample_surface,
)
from catpose.pipeline import PoseEstimator
from catpose.train.stages import _Templates

p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument("--train", required=True)
p.add_argument("--test", required=True)
p.add_argument("--run", required=True)
p.add_argument("--offsets", required=True, help="cache of the training fits (.npz)")
p.add_argument("--k", type=int, default=8)
p.add_argument("--n", type=int, default=40)
p.add_argument("--fit-steps", type=int, default=200)
p.add_argument("--steps", type=int, default=100)
p.add_argument("--prior", type=float, default=1e-4)
p.add_argument("--modes", default="gt_pca,est_pca,est_pcapose")  # and est_gated
p.add_argument("--gate", type=float, default=0.7, help="est_gated: least consistency score")
a = p.parse_args()
torch.set_num_threads(2)
T = _Templates("mesh", 0)
gen = torch.Generator().manual_seed(0)
t0 = time.time()

if not Path(a.offsets).is_file():
    ds = ObjectCropDataset(a.train, 512, 64, ground_truth=True, seed=1)
    seen, clouds = set(), collections.defaultdict(list)
    for i in range(len(ds)):
        item = ds[i]
        if item["ground_truth"].mesh in seen or item["coarse"] is None:
            continue
        seen.add(item["ground_truth"].mesh)
        cloud = item["coarse"].float()
        clouds[item["category"]].append(cloud[torch.randperm(len(cloud), generator=gen)[:2048]])
    fits = {}
    for c, cl in clouds.items():
        C = torch.stack(cl)
        fits[c] = fit_template_offsets(T.get(c), C, a.fit_steps, gen)
        print(f"fitted {len(C)} {c} coarse clouds ({time.time() - t0:.0f}s)", flush=True)
    np.savez(a.offsets, **fits)

off = np.load(a.offsets)
basis = {}
for c in off.files:
    X = off[c].reshape(len(off[c]), -1).astype(np.float64)
    mu = X.mean(0)
    _, S, Vt = np.linalg.svd(X - mu, full_matrices=False)
    k = min(a.k, len(S))
    sigma = S[:k] / np.sqrt(max(1, len(X) - 1))
    basis[c] = (
        torch.tensor(mu, dtype=torch.float32).view(-1, 3),
        torch.tensor(Vt[:k] * sigma[:, None], dtype=torch.float32).view(k, -1, 3),
    )


def fit(observed, category, free_pose):
    tpl = T.get(category)
    V, F = tpl["vertices"], tpl["faces"]
    g = torch.Generator().manual_seed(0)
    mu, B = basis[category]
    coef = torch.zeros(B.shape[0], requires_grad=True)
    w, t, ls = (torch.zeros(3, requires_grad=True), torch.zeros(3, requires_grad=True),
                torch.zeros((), requires_grad=True))  # fmt: skip
    opt = torch.optim.Adam([coef, w, t, ls] if free_pose else [coef], lr=3e-2)
    for _ in range(a.steps):
        shape = V + mu + (coef[:, None, None] * B).sum(0)
        o = torch.exp(ls) * (observed @ axis_angle_to_matrix(w).T) + t if free_pose else observed
        loss = 3 * nearest_neighbors(o, sample_surface(shape, F, 2048, g)).distances.mean()
        loss = loss + a.prior * (coef**2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return (V + mu + (coef[:, None, None] * B).sum(0)).detach()


est = PoseEstimator.from_checkpoint(a.run, refine="icp")
test = ObjectCropDataset(a.test, num_points=est.config.data.num_points, ground_truth=True, seed=0)
modes = a.modes.split(",")
res = collections.defaultdict(lambda: collections.defaultdict(list))
for i in range(min(a.n, len(test))):
    item = test[i]
    c, truth = item["category"], item["ground_truth"]
    true_mesh = test.truth_mesh(truth)
    observed = item["points"].double()
    e = est.estimate_points(observed, item["intrinsics"], c, seed=i)
    tpl = T.get(c)
    r = res[c]
    r["template"].append(shape_chamfer(TriangleMesh(tpl["vertices"].double(), tpl["faces"]), true_mesh, 2048, i))  # fmt: skip
    r["deformnet"].append(shape_chamfer(e.mesh, true_mesh, 2048, i))
    for m in modes:
        if m == "est_gated":  # the fit only where the render-consistency score trusts the pose
            if e.score >= a.gate:
                d = fit(e.similarity.inverse().apply(observed).float(), c, False)
            else:
                d = e.mesh.vertices.float()
            r[m].append(shape_chamfer(TriangleMesh(d.double(), tpl["faces"]), true_mesh, 2048, i))
            r["gate_kept"].append(float(e.score >= a.gate))
            continue
        pose = Similarity.from_matrix(truth.sRT.double()) if m.startswith("gt") else e.similarity
        d = fit(pose.inverse().apply(observed).float(), c, m.endswith("pose"))
        r[m].append(shape_chamfer(TriangleMesh(d.double(), tpl["faces"]), true_mesh, 2048, i))
cols = ["template", "deformnet", *modes]
print("category " + " ".join(f"{x:>12s}" for x in cols))
rows = []
for c in sorted(res):
    v = [np.mean(res[c][x]) for x in cols]
    rows.append(v)
    print(f"{c:8s} " + " ".join(f"{x:12.2f}" for x in v))
m = np.mean(rows, 0)
if "est_gated" in modes:
    kept = {c: np.mean(res[c]["gate_kept"]) for c in sorted(res)}
    print("est_gated fitted share: " + ", ".join(f"{c} {v:.2f}" for c, v in kept.items()))
print("mean     " + " ".join(f"{x:12.2f}" for x in m))
print("ratio    " + " ".join(f"{x / m[0]:12.2f}" for x in m))
