import sys

from catpose.data.crops import ObjectCropDataset
from catpose.train.checkpoints import load_checkpoint
from catpose.train.config import TrainConfig, config_from_dict
from catpose.train.stages import DeformStage

state = load_checkpoint(sys.argv[1])
config = config_from_dict(TrainConfig, state["config"])
stage = DeformStage(config)
stage.net.load_state_dict(state["model"])
net = stage.net
ds = ObjectCropDataset(
    sys.argv[2], config.data.num_points, config.data.min_pixels, ground_truth=False, seed=1
)
item = ds[0]
c = item["category"]
v = stage.templates.get(c)["vertices"][None]
feats = {}


def hook(name):
    def f(m, i, o):
        feats[name] = o

    return f


for name, m in net.head.named_children():
    m.register_forward_hook(hook("head" + name))
tpl = net.template_encoder(v)
obs = net.encode_observed(item["points"][None])
for l, f in enumerate(tpl.layers):
    print(
        "tpl layer",
        l,
        tuple(f.shape),
        "std over points",
        float(f.std(1).mean()),
        "mean abs",
        float(f.abs().mean()),
    )
print(
    "tpl global",
    float(tpl.global_feature.abs().mean()),
    "obs global",
    float(obs.global_feature.abs().mean()),
)
off = net(v, item["points"][None])
for k, f in feats.items():
    print(
        k,
        tuple(f.shape),
        "frac>0",
        float((f > 0).float().mean()),
        "std over vertices",
        float(f.std(1).mean()),
    )
loss = off.pow(2).sum()
loss.backward()
for n, p in net.named_parameters():
    if p.grad is not None and ("head" in n or "0." in n[:30]):
        print(n, f"{float(p.grad.norm()):.2e}", f"w {float(p.norm()):.2e}")
