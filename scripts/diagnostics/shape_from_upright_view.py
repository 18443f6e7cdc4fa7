"""Issue-15 diagnostic: can the shape be read off one upright view, before any pose?

The supporting plane (:func:`catpose.refine.support_plane`, label-free) gives the up axis,
so the observed points can be taken into a gravity frame where only yaw, translation and
scale are unknown. Yaw-invariant features of that view (horizontal spread over height,
a (height, radius) histogram, the radius profile in five height bands, all relative to
the observed height) are regressed by ridge regression onto the coefficients of a linear
shape space: PCA of free per-vertex fits of each training instance's template to its
coarse cloud (stage 1's loss and supervision). Test instances (the held-out shape split)
get the regressed shape; its Chamfer (x1e-3) to the true mesh is compared with the
template's and with the mean of the training fits.

Measured 2026-12-17 on the demo's data (fresh clone of bb476af; 118 training instances,
337 crops, 78 held-out test instances), ratio regressed / template CD:

    features  modes ridge  bottle bowl camera can  laptop mug   mean CD (template 3.79)
    all       4     30     3.41   3.06 2.31   0.33 0.26   0.72  5.79
    all       4     300    2.68   1.15 1.23   0.65 0.28   0.69  3.85
    prof      4     10     7.50   0.96 1.49   0.90 0.25   0.74
    base      4     10     1.31   1.04 1.21   1.03 0.38   0.76

The laptop's lid angle and the mug's proportions are readable from the upright view (0.25
and 0.7 of the template error with any setting); cans only with the histogram features;
bottles, bowls and cameras extrapolate badly into the held-out quadrant (their mean of
the training fits is already worse than the template there: bottle 3.37 vs 2.42). With
about 20 training instances per category the regression over-fits (training R^2 0.86-
0.94 with the full feature set at ridge 1).

Usage: python scripts/diagnostics/shape_from_upright_view.py --run runs/demo
          --offsets /tmp/offsets.npz [--k 4] [--ridge 30] [--features all|prof|base]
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
from catpose.geometry import TriangleMesh
from catpose.train.stages import _Templates

torch.set_num_threads(2)
p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
p.add_argument(
    "--run", required=True, help="a demo run folder (RUN/data/{train,test} with coarse clouds)"
)
p.add_argument("--offsets", required=True, help="cache of the training fits (.npz)")
p.add_argument("--k", type=int, default=4, help="shape modes")
p.add_argument("--ridge", type=float, default=30.0, help="ridge weight on standardised features")
p.add_argument("--features", choices=("all", "prof", "base"), default="all")
a = p.parse_args()
run, K, LAM = Path(a.run), a.k, a.ridge
T = _Templates("mesh", 0)
gen = torch.Generator().manual_seed(0)
t0 = time.time()
offsets_path = Path(a.offsets)

train = ObjectCropDataset(run / "data/train", 512, 64, support=True, seed=1)
test = ObjectCropDataset(run / "data/test", 512, 64, ground_truth=True, support=True, seed=0)


def upright_points(points, up):
    up = up / up.norm()
    y = torch.tensor([0.0, 1.0, 0.0], dtype=up.dtype)
    v = torch.linalg.cross(up, y)
    s, c = v.norm(), up @ y
    vx = torch.tensor([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]], dtype=up.dtype)
    R = torch.eye(3, dtype=up.dtype) + vx + vx @ vx * ((1 - c) / (s**2 + 1e-12))
    return points @ R.T


def features(points, up):
    p = upright_points(points.double(), up.double()).numpy()
    y = p[:, 1] - np.percentile(p[:, 1], 1)
    H = max(np.percentile(y, 99), 1e-6)
    xz = p[:, [0, 2]] - np.median(p[:, [0, 2]], axis=0)
    cov = np.cov(xz.T) / H**2
    ev = np.sort(np.linalg.eigvalsh(cov))
    r = np.linalg.norm(xz, axis=1) / H
    hist, _, _ = np.histogram2d(
        np.clip(y / H, 0, 1), np.clip(r, 0, 1.5), bins=(6, 6), range=((0, 1), (0, 1.5))
    )
    hist = hist.ravel() / len(p)
    # width profile: radius percentiles in height bands
    prof = []
    for lo in np.linspace(0, 0.8, 5):
        sel = (y / H >= lo) & (y / H < lo + 0.2)
        prof += list(np.percentile(r[sel], [50, 90])) if sel.sum() > 3 else [0.0, 0.0]
    base = [np.log(ev[1] + 1e-9), np.log(ev[0] + 1e-9), ev[0] / (ev[1] + 1e-12)]
    mode = a.features
    if mode == "prof":
        return np.concatenate([base, prof])
    if mode == "base":
        return np.array(base)
    return np.concatenate([base, hist, prof])


# ---- training crops: features, keyed by instance
feats = collections.defaultdict(list)  # category -> [(model_key, feature)]
coarse = {}
for i in range(len(train)):
    it = train[i]
    if it["coarse"] is None or it.get("up") is None:
        continue
    k = train._items[i].model_key
    coarse.setdefault((it["category"], k), it["coarse"].float())
    feats[it["category"]].append((k, features(it["points"], it["up"])))
print(
    "train crops",
    sum(len(v) for v in feats.values()),
    "instances",
    len(coarse),
    f"{time.time() - t0:.0f}s",
    flush=True,
)

if not offsets_path.is_file():
    fits = {}
    for c in sorted({c for c, _ in coarse}):
        keys = sorted(k for cc, k in coarse if cc == c)
        C = torch.stack(
            [
                coarse[(c, k)][torch.randperm(len(coarse[(c, k)]), generator=gen)[:2048]]
                for k in keys
            ]
        )
        offsets = fit_template_offsets(T.get(c), C, 200, gen)
        fits[c + "|keys"] = np.array(keys)
        fits[c] = offsets
        print(f"fitted {len(C)} {c} ({time.time() - t0:.0f}s)", flush=True)
    np.savez(offsets_path, **fits)
off = np.load(offsets_path)

model = {}
for c in sorted(feats):
    keys = list(off[c + "|keys"])
    X = off[c].reshape(len(keys), -1).astype(np.float64)
    mu = X.mean(0)
    _, S, Vt = np.linalg.svd(X - mu, full_matrices=False)
    k = min(K, len(S))
    coefs = (X - mu) @ Vt[:k].T  # (n, k)
    index = {kk: j for j, kk in enumerate(keys)}
    F_ = np.stack([f for kk, f in feats[c]])
    Y = np.stack([coefs[index[kk]] for kk, f in feats[c]])
    fm, fs = F_.mean(0), F_.std(0) + 1e-6
    Z = (F_ - fm) / fs
    A = np.c_[Z, np.ones(len(Z))]
    W = np.linalg.solve(A.T @ A + LAM * np.eye(A.shape[1]), A.T @ Y)
    model[c] = (mu, Vt[:k], fm, fs, W)
    print(
        c,
        "instances",
        len(keys),
        "crops",
        len(F_),
        "train R2",
        1 - ((A @ W - Y) ** 2).sum() / ((Y - Y.mean(0)) ** 2).sum(),
    )

res = collections.defaultdict(lambda: collections.defaultdict(list))
for i in range(len(test)):
    it = test[i]
    c = it["category"]
    if it.get("up") is None or c not in model:
        continue
    mu, B, fm, fs, W = model[c]
    tpl = T.get(c)
    true_mesh = test.truth_mesh(it["ground_truth"])
    z = (features(it["points"], it["up"]) - fm) / fs
    coef = np.r_[z, 1.0] @ W
    shape = tpl["vertices"].double() + torch.tensor(mu + coef @ B).view(-1, 3)
    meanshape = tpl["vertices"].double() + torch.tensor(mu).view(-1, 3)
    r = res[c]
    r["template"].append(
        shape_chamfer(TriangleMesh(tpl["vertices"].double(), tpl["faces"]), true_mesh, 2048, i)
    )
    r["mean_fit"].append(shape_chamfer(TriangleMesh(meanshape, tpl["faces"]), true_mesh, 2048, i))
    r["regressed"].append(shape_chamfer(TriangleMesh(shape, tpl["faces"]), true_mesh, 2048, i))
cols = ["template", "mean_fit", "regressed"]
rows = []
for c in sorted(res):
    v = [np.mean(res[c][x]) for x in cols]
    rows.append(v)
    print(
        f"{c:8s} n={len(res[c]['template']):3d} "
        + " ".join(f"{x:8.2f}" for x in v)
        + f"  ratio {v[2] / v[0]:.2f}"
    )
m = np.mean(rows, 0)
print(
    "mean           " + " ".join(f"{x:8.2f}" for x in m) + f"  ratio {m[2] / m[0]:.2f}",
    f"{time.time() - t0:.0f}s",
)
