"""Per-category template vs deformed CD (x1e-3) of a deform checkpoint on a crop folder (all items)."""

import collections
import sys

import numpy as np
import torch

from catpose.data.crops import ObjectCropDataset
from catpose.geometry import chamfer_distance, sample_surface
from catpose.train.checkpoints import load_checkpoint
from catpose.train.config import TrainConfig, config_from_dict
from catpose.train.stages import DeformStage

state = load_checkpoint(sys.argv[1])
config = config_from_dict(TrainConfig, state["config"])
stage = DeformStage(config)
stage.net.load_state_dict(state["model"])
stage.net.eval()
ds = ObjectCropDataset(
    sys.argv[2], config.data.num_points, config.data.min_pixels, ground_truth=True, seed=1
)
gen = torch.Generator().manual_seed(0)
out = collections.defaultdict(lambda: ([], []))
with torch.no_grad():
    for i in range(len(ds)):
        item = ds[i]
        c = item["category"]
        tpl = stage.templates.get(c)
        d = stage.deformed(stage.net, c, item["points"][None])[0]
        truth = ds.truth_mesh(item["ground_truth"])
        t = sample_surface(truth.vertices.float(), truth.faces, 2048, gen)
        sd = sample_surface(d, tpl["faces"], 2048, gen)
        st = sample_surface(tpl["vertices"], tpl["faces"], 2048, gen)
        out[c][0].append(1e3 * float(chamfer_distance(st, t)))
        out[c][1].append(1e3 * float(chamfer_distance(sd, t)))
rows = []
for c in sorted(out):
    a, b = np.mean(out[c][0]), np.mean(out[c][1])
    rows.append((a, b))
    print(f"{c:7s} n={len(out[c][0]):3d} template {a:.2f} deformed {b:.2f} ratio {b / a:.2f}")
a, b = np.mean([r[0] for r in rows]), np.mean([r[1] for r in rows])
print(f"mean over categories: template {a:.2f} deformed {b:.2f} ratio {b / a:.2f}")
