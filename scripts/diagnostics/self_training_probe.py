"""Issue-16 probe: self-training RegistrationNet through render-verified pseudo-poses.

1. Ours+ICP (the run's model) estimates every training crop; the pose is kept as a
   pseudo-label where its consistency score (``catpose.refine.consistency``: rendered
   visible points vs the observation) is >= TAU. The ground truth is read only to print
   how many kept pseudo-poses are within 10deg5cm (a diagnostic), and dropped before
   training.
2. Starting from RUN/register/best.ckpt, STEPS more steps of stage 2's template-view loss
   plus W x the same contrastive correspondence loss on the real crops, whose observed
   points get their object-frame places from the pseudo-pose. W=0 is the control: the
   same steps on template views only.
3. The result is saved as OUT/register/best.ckpt; evaluate it with
   ``catpose eval --data RUN/data/test --model OUT --out OUT/report --methods ours,ours+icp``.

Measured 2026-12-16 on the demo run of b3517d2 (pseudo-labels: TAU 0.7 keeps 111 of 338
crops, 84.7 % of them within 10deg5cm, against 46.7 % of all; TAU 0.8: 73, 93.2 %), 200
steps, lr 3e-4, 78 held-out test instances (mAP IoU50 / 5deg5cm / 10deg5cm):
  W=1:  Ours 67.1 / 12.8 / 24.0, Ours+ICP 72.2 / 37.2 / 53.0
  W=0:  Ours 46.5 /  2.2 / 16.4, Ours+ICP 71.7 / 33.8 / 43.3
  (the demo model itself: Ours 52.3 / 4.6 / 20.3; ICP baseline 58.6 / 13.1 / 24.3)
One round, one seed. The pseudo-labels are cached in /tmp/s3/pseudo.pt (delete it for a
new run).

Usage: python scripts/diagnostics/self_training_probe.py RUN OUT STEPS TAU W LR
"""
import sys, time, collections, numpy as np, torch
from pathlib import Path
torch.set_num_threads(2)
from catpose.train.checkpoints import load_checkpoint, save_checkpoint
from catpose.train.config import TrainConfig, config_from_dict
from catpose.train.stages import RegisterStage
from catpose.train.batches import collate_crops
from catpose.data.crops import ObjectCropDataset
from catpose.pipeline import PoseEstimator, box_pose
from catpose.losses import correspondence_contrastive_loss
from catpose.eval.nocs_metrics import rotation_translation_error
run, out = Path(sys.argv[1]), Path(sys.argv[2]); steps, tau, w, lr = int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6])
state = load_checkpoint(run / "register/best.ckpt", "register")
config = config_from_dict(TrainConfig, state["config"])
deform_state = load_checkpoint(run / "deform/last.ckpt", "deform")
ds = ObjectCropDataset(run / "data/train", num_points=config.data.num_points, ground_truth=True, seed=0)
items = [ds[i] for i in range(len(ds))]
t0 = time.time()
pseudo = []
cache = Path('/tmp/s3/pseudo.pt')
if w > 0 and cache.is_file():
    pseudo = torch.load(cache, weights_only=False)
elif w > 0:
    est = PoseEstimator.from_checkpoint(run, refine="icp")
    for i, it in enumerate(items):
        try:
            e = est.estimate_points(it["points"].double(), it["intrinsics"], it["category"], seed=i)
        except Exception:
            pseudo.append(None); continue
        places = e.similarity.inverse().apply(it["points"].double()).float()
        srt, _ = box_pose(e.similarity, e.mesh)
        deg, cm = rotation_translation_error(srt, it["ground_truth"].sRT.numpy(), it["category"], it["ground_truth"].handle_visible)  # diagnostic only
        pseudo.append((e.score, places, deg <= 10 and cm <= 5))
    ok = [p for p in pseudo if p is not None]
    for t in (0.5, 0.6, 0.7, 0.8):
        kept = [p for p in ok if p[0] >= t]
        print(f"tau {t}: kept {len(kept)}/{len(ok)}, within 10deg5cm {100*np.mean([p[2] for p in kept]) if kept else 0:.1f}% (all: {100*np.mean([p[2] for p in ok]):.1f}%)", flush=True)
    print(f"pseudo-labels {time.time()-t0:.0f}s", flush=True)
    torch.save(pseudo, cache)
for it in items: it.pop("ground_truth", None)
stage = RegisterStage(config, deform_state)
stage.net.load_state_dict(state["model"]); net = stage.net; net.train()
opt = torch.optim.Adam(net.parameters(), lr=lr)
bycat = collections.defaultdict(list)
for i, it in enumerate(items): bycat[it["category"]].append(i)
cats = sorted(bycat); rng = np.random.default_rng(0); cfg = config.register.template_views; hist = []
for step in range(steps):
    c = cats[step % len(cats)]; idx = rng.choice(bycat[c], size=min(8, len(bycat[c])), replace=False)
    batch = collate_crops([items[i] for i in idx], [int(i) for i in idx])
    loss, parts = stage.loss(batch, 10_000 + step)
    lp = torch.zeros(())
    if w > 0:
        sel = [k for k, i in enumerate(idx) if pseudo[i] is not None and pseudo[i][0] >= tau]
        if sel:
            deformed, mesh_points = stage._deform_and_sample(batch, 10_000 + step)
            pts = batch["points"][sel]; mp = mesh_points[sel]
            gens = [g for k, g in enumerate(stage._groups(batch, 10_000 + step, 2)) if k in sel]
            r = net(mp, pts, generator=gens)
            places = torch.stack([pseudo[idx[k]][1] for k in sel])
            lp = correspondence_contrastive_loss(r.mesh_features, r.observed_features, mp, places, cfg.radius, cfg.temperature).mean()
    total = loss + w * lp
    opt.zero_grad(); total.backward(); opt.step(); hist.append((parts.get("views", 0.0), float(lp.detach())))
    if (step + 1) % 40 == 0: print(f"step {step+1} views {np.mean([h[0] for h in hist[-40:]]):.3f} pseudo {np.mean([h[1] for h in hist[-40:]]):.3f} {time.time()-t0:.0f}s", flush=True)
(out / "register").mkdir(parents=True, exist_ok=True)
save_checkpoint(out / "register/best.ckpt", {**{k: v for k, v in state.items() if k not in ("format", "version")}, "model": net.state_dict()})
print("saved", time.time() - t0)
