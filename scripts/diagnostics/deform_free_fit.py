"""Upper bound of what stage 1's supervision can give: per instance, free per-vertex
offsets of the template fitted by Adam to its coarse cloud with the same loss as stage 1
(3 CD + lap_weight Lap + 0.01 NC), then the Chamfer (x1e-3) of template, fit and coarse
cloud to the true mesh, per category.

Usage: python scripts/diagnostics/deform_free_fit.py CROPS [STEPS=200] [LAP_WEIGHT=0.1] [INSTANCES=36]
(CROPS: a `catpose synth` folder after `catpose coarse-pc`). Measured 2026-12-16 on 40
demo-spec scenes: template 3.91 -> fit 0.29, coarse cloud 0.29 from the truth.
"""

import collections
import sys

import numpy as np
import torch

torch.set_num_threads(2)
from catpose.data.crops import ObjectCropDataset
from catpose.geometry import chamfer_distance, sample_surface
from catpose.losses import mesh_laplacian_loss, normal_consistency
from catpose.train.stages import _Templates

ds = ObjectCropDataset(sys.argv[1], 512, 64, ground_truth=True, seed=1)
steps = int(sys.argv[2]) if len(sys.argv) > 2 else 200
wl = float(sys.argv[3]) if len(sys.argv) > 3 else 0.1
T = _Templates("mesh", 0)
seen = set()
out = collections.defaultdict(list)
gen = torch.Generator().manual_seed(0)
for i in range(len(ds)):
    item = ds[i]
    key = item["ground_truth"].mesh
    if key in seen or item["coarse"] is None:
        continue
    seen.add(key)
    c = item["category"]
    tpl = T.get(c)
    truth = ds.truth_mesh(item["ground_truth"])
    t = sample_surface(truth.vertices.float(), truth.faces, 4096, gen)
    V = tpl["vertices"]
    F = tpl["faces"]
    coarse = item["coarse"]
    D = torch.zeros_like(V, requires_grad=True)
    opt = torch.optim.Adam([D], lr=2e-3)
    for _ in range(steps):
        d = V + D
        sd = sample_surface(d, F, 1024, gen)
        loss = (
            3 * chamfer_distance(sd, coarse)
            + wl * mesh_laplacian_loss(V[None], d[None], F, tpl["laplacian"]).mean()
            + 0.01 * normal_consistency(d[None], F, tpl["adjacency"]).mean()
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        d = V + D
        ct = 1e3 * float(chamfer_distance(sample_surface(V, F, 4096, gen), t))
        cd = 1e3 * float(chamfer_distance(sample_surface(d, F, 4096, gen), t))
        cc = 1e3 * float(chamfer_distance(coarse, t))
    out[c].append((ct, cd, cc))
    if sum(len(v) for v in out.values()) >= int(sys.argv[4] if len(sys.argv) > 4 else 36):
        break
for c in sorted(out):
    a = np.array(out[c]).mean(0)
    print(
        f"{c:7s} n={len(out[c])} template {a[0]:.2f} fitted {a[1]:.2f} coarse-vs-truth {a[2]:.2f} ratio {a[1] / a[0]:.2f}"
    )
m = np.array([np.array(out[c]).mean(0) for c in out]).mean(0)
print("mean", m, m[1] / m[0])
