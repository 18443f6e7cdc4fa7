"""Stage-1 architecture probe: train a deformation network on crop folders (no pose
label: the loss is stage 1's, against the coarse clouds) with a cosine schedule, then the
per-category template vs deformed Chamfer (x1e-3) to the true meshes of test folders.

--net: (default) DeformNet from training/cpu.yaml (--set overrides it); --pn a PointNet
encoder + MLP head; ri / ripn a rotation-invariant descriptor code (+ PointNet); lowrank /
lowrank_ri a 12-mode per-vertex basis with predicted coefficients. --oracle feeds the
object-frame coarse cloud (train) / true surface (test) instead of the camera-frame crop.
--train and --test take comma-separated folders. Results of 2026-12-16 are in the issue
15 closing note (e.g. lowrank on 200 scenes: held-out ratio 0.86).

Example: python scripts/diagnostics/deform_probe.py --train A,B --test T --steps 1200 --lr 3e-3 --net lowrank
"""

import argparse
import collections
import time

import numpy as np
import torch

p = argparse.ArgumentParser()
p.add_argument("--train", required=True)
p.add_argument("--test", required=True)
p.add_argument("--steps", type=int, default=400)
p.add_argument("--lr", type=float, default=1e-3)
p.add_argument("--set", nargs="*", default=[])
p.add_argument("--threads", type=int, default=2)
p.add_argument("--pn", action="store_true")
p.add_argument("--net", default="")
p.add_argument("--oracle", action="store_true")
p.add_argument("--ntest", type=int, default=120)
p.add_argument("--bs", type=int, default=8)
a = p.parse_args()
torch.set_num_threads(a.threads)
torch.manual_seed(0)
from catpose.data.crops import ObjectCropDataset
from catpose.geometry import chamfer_distance, sample_surface
from catpose.train.batches import collate_crops
from catpose.train.config import load_config
from catpose.train.stages import DeformStage

config = load_config("training/cpu.yaml", a.set)
items = []
for tdir in a.train.split(","):
    train = ObjectCropDataset(tdir, 512, 64, ground_truth=False, seed=0)
    items += [train[i] for i in range(len(train))]
items = [it for it in items if it["coarse"] is not None]
if a.oracle:
    g0 = torch.Generator().manual_seed(5)
    for it in items:
        it["points"] = it["coarse"][
            torch.randperm(it["coarse"].shape[0], generator=g0)[:512]
        ].float()
bycat = collections.defaultdict(list)
for i, it in enumerate(items):
    bycat[it["category"]].append(i)
stage = DeformStage(config)


class PN(torch.nn.Module):
    def __init__(s, w=256):
        super().__init__()
        s.enc = torch.nn.Sequential(
            torch.nn.Linear(3, 64),
            torch.nn.GELU(),
            torch.nn.Linear(64, 128),
            torch.nn.GELU(),
            torch.nn.Linear(128, w),
        )
        s.head = torch.nn.Sequential(
            torch.nn.Linear(w + 3, 256),
            torch.nn.GELU(),
            torch.nn.Linear(256, 128),
            torch.nn.GELU(),
            torch.nn.Linear(128, 3),
        )

    def forward(s, tv, obs):
        o = obs - obs.mean(1, keepdim=True)
        o = o / o.norm(dim=-1).amax(1, keepdim=True)[..., None]
        g = s.enc(o).amax(1)
        return 0.1 * s.head(torch.cat([tv, g[:, None].expand(-1, tv.shape[1], -1)], -1))


def ri_descriptor(obs):
    c = obs - obs.mean(1, keepdim=True)
    s = c.pow(2).sum(-1).mean(1).sqrt()[:, None]
    r = c.norm(dim=-1) / s
    g = torch.Generator().manual_seed(0)
    i = torch.randint(obs.shape[1], (2048,), generator=g)
    j = torch.randint(obs.shape[1], (2048,), generator=g)
    d2 = (c[:, i] - c[:, j]).norm(dim=-1) / s

    def hist(x, bins, hi):
        centres = torch.linspace(0, hi, bins)
        w = torch.exp(-0.5 * ((x[..., None] - centres) / (hi / bins)) ** 2)
        return w.mean(1) / w.mean(1).sum(-1, keepdim=True)

    cov = c.transpose(1, 2) @ c / obs.shape[1] / (s[..., None] ** 2)
    ev = torch.linalg.eigvalsh(cov)
    return torch.cat([hist(r, 16, 3.0), hist(d2, 24, 4.0), ev], -1)


class RI(torch.nn.Module):
    def __init__(s, pn=False, w=128):
        super().__init__()
        s.pn = PN() if pn else None
        s.code = torch.nn.Sequential(
            torch.nn.Linear(43, 128), torch.nn.GELU(), torch.nn.Linear(128, w)
        )
        s.head = torch.nn.Sequential(
            torch.nn.Linear(w + 3 + (256 if pn else 0), 256),
            torch.nn.GELU(),
            torch.nn.Linear(256, 128),
            torch.nn.GELU(),
            torch.nn.Linear(128, 3),
        )

    def forward(s, tv, obs):
        g = s.code(ri_descriptor(obs))
        parts = [tv, g[:, None].expand(-1, tv.shape[1], -1)]
        if s.pn is not None:
            o = obs - obs.mean(1, keepdim=True)
            o = o / o.norm(dim=-1).amax(1, keepdim=True)[..., None]
            parts.append(s.pn.enc(o).amax(1)[:, None].expand(-1, tv.shape[1], -1))
        return 0.1 * s.head(torch.cat(parts, -1))


def fourier(x):
    f = [x] + [fn(x * (2**k) * 3.14159) for k in range(3) for fn in (torch.sin, torch.cos)]
    return torch.cat(f, -1)


class LowRank(torch.nn.Module):
    def __init__(s, k=12, pn=True):
        super().__init__()
        s.k = k
        s.pn = PN() if pn else None
        s.basis = torch.nn.Sequential(
            torch.nn.Linear(21 + 6, 256),
            torch.nn.GELU(),
            torch.nn.Linear(256, 256),
            torch.nn.GELU(),
            torch.nn.Linear(256, 3 * k),
        )
        s.coef = torch.nn.Sequential(
            torch.nn.Linear(43 + 6 + (256 if pn else 0), 256),
            torch.nn.GELU(),
            torch.nn.Linear(256, k),
        )

    def forward(s, tv, obs):
        summ = torch.cat([tv.mean(1), tv.std(1)], -1)
        b = s.basis(torch.cat([fourier(tv), summ[:, None].expand(-1, tv.shape[1], -1)], -1)).view(
            *tv.shape[:2], s.k, 3
        )
        feats = [ri_descriptor(obs), summ]
        if s.pn is not None:
            o = obs - obs.mean(1, keepdim=True)
            o = o / o.norm(dim=-1).amax(1, keepdim=True)[..., None]
            feats.append(s.pn.enc(o).amax(1))
        c = s.coef(torch.cat(feats, -1))
        return 0.1 * (b * c[:, None, :, None]).sum(2)


if a.pn:
    stage.net = PN()
if a.net == "lowrank":
    stage.net = LowRank()
if a.net == "lowrank_ri":
    stage.net = LowRank(pn=False)
if a.net == "ri":
    stage.net = RI()
if a.net == "ripn":
    stage.net = RI(pn=True)
net = stage.net
opt = torch.optim.Adam(net.parameters(), lr=a.lr)
sched = torch.optim.lr_scheduler.LambdaLR(
    opt, lambda s: min(1.0, (s + 1) / 30) * (0.5 * (1 + np.cos(np.pi * s / a.steps)))
)
rng = np.random.default_rng(0)
cats = sorted(bycat)
hist = []
t0 = time.time()
for step in range(a.steps):
    c = cats[step % len(cats)]
    idx = rng.choice(bycat[c], size=min(a.bs, len(bycat[c])), replace=False)
    batch = collate_crops([items[i] for i in idx], [int(i) for i in idx])
    loss, parts = stage.loss(batch, step)
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    hist.append(parts["cd"])
    if (step + 1) % 60 == 0:
        print(
            f"step {step + 1} train cd(x1e3) {1e3 * np.mean(hist[-60:]):.3f}  {time.time() - t0:.0f}s",
            flush=True,
        )
net.eval()
for tdir in a.test.split(","):
    print("TEST", tdir)
    test = ObjectCropDataset(tdir, 512, 64, ground_truth=True, seed=1)
    gen = torch.Generator().manual_seed(0)
    out = collections.defaultdict(lambda: ([], []))
    order = np.random.default_rng(1).permutation(len(test))[: a.ntest]
    with torch.no_grad():
        for i in order:
            item = test[int(i)]
            c = item["category"]
            tpl = stage.templates.get(c)
            pts = item["points"]
            truth = test.truth_mesh(item["ground_truth"])
            if a.oracle:
                pts = sample_surface(truth.vertices.float(), truth.faces, 512, gen)
            d = stage.deformed(net, c, pts[None])[0]
            truth = test.truth_mesh(item["ground_truth"])
            t = sample_surface(truth.vertices.float(), truth.faces, 2048, gen)
            out[c][0].append(
                1e3
                * float(
                    chamfer_distance(sample_surface(tpl["vertices"], tpl["faces"], 2048, gen), t)
                )
            )
            out[c][1].append(
                1e3 * float(chamfer_distance(sample_surface(d, tpl["faces"], 2048, gen), t))
            )
    rows = []
    for c in sorted(out):
        x, y = np.mean(out[c][0]), np.mean(out[c][1])
        rows.append((x, y))
        print(f"{c:7s} n={len(out[c][0]):3d} template {x:.2f} deformed {y:.2f} ratio {y / x:.2f}")
    x, y = np.mean([r[0] for r in rows]), np.mean([r[1] for r in rows])
    print(f"MEAN template {x:.2f} deformed {y:.2f} ratio {y / x:.2f}  time {time.time() - t0:.0f}s")
