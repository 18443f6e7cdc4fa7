"""DeformNet: invariance to the observation's shift and scale, gradients, batching."""

import torch

from catpose.models import DeformNet, DeformNetConfig
from catpose.shapes import template

SMALL = DeformNetConfig(
    channels=(16, 16, 32, 32, 64), neighbours=8, observed_points=256, head=(64,)
)


def _inputs(batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    vertices = template("mug").vertices.float()[None].expand(batch, -1, -1).contiguous()
    observed = torch.rand(batch, 256, 3, generator=g) * torch.tensor([0.08, 0.1, 0.09]) + 0.5
    return vertices, observed


def test_offsets_unchanged_when_the_observation_is_shifted_and_scaled():
    torch.manual_seed(0)
    net = DeformNet().eval()  # the default architecture
    vertices, observed = _inputs(2)
    observed = torch.cat([observed, observed], dim=1)[:, :1024]
    with torch.no_grad():
        base = net(vertices, observed)
        moved = net(vertices, observed * 7.5 + torch.tensor([1.0, -0.4, 2.0]))
    assert base.shape == vertices.shape
    assert (base - moved).abs().max() < 1e-4
    with torch.no_grad():  # but it does look at the observation
        other = net(vertices, torch.rand_like(observed))
    assert (base - other).abs().max() > 1e-4


def test_every_parameter_receives_gradient():
    torch.manual_seed(1)
    net = DeformNet(SMALL)
    vertices, observed = _inputs(2)
    net(vertices, observed).square().sum().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing


def test_batch_of_one_matches_batch_rows_and_is_deterministic():
    torch.manual_seed(2)
    net = DeformNet(SMALL).eval()
    vertices, observed = _inputs(3, seed=4)
    with torch.no_grad():
        batched = net(vertices, observed)
        single = net(vertices[1:2], observed[1:2])
    assert single.shape == (1, vertices.shape[1], 3)
    assert torch.allclose(batched[1:2], single, atol=1e-5)
    torch.manual_seed(2)
    again = DeformNet(SMALL).eval()
    with torch.no_grad():
        assert torch.equal(again(vertices, observed), batched)


def test_ms_ablation_drops_the_cross_attention():
    torch.manual_seed(3)
    ablated = DeformNet(DeformNetConfig(**{**SMALL.__dict__, "multiscale": False}))
    assert len(ablated.enhance) == 0 and len(DeformNet(SMALL).enhance) == 5
    vertices, observed = _inputs(1)
    assert ablated(vertices, observed).shape == vertices.shape


def test_a_shared_template_is_encoded_once_with_the_same_offsets_and_gradients():
    """A batch of one category repeats its template: DeformNet encodes it once. Outputs
    and every parameter's gradient must equal those of encoding every row on its own
    (rows run one at a time, where nothing is shared), float64."""
    torch.manual_seed(5)
    net = DeformNet(SMALL).double()
    vertices, observed = _inputs(3, seed=6)
    vertices, observed = vertices.double(), observed.double()
    target = torch.randn(vertices.shape, generator=torch.Generator().manual_seed(7)).double()
    shared = net(vertices, observed)
    grads = torch.autograd.grad((shared * target).sum(), list(net.parameters()))
    rows = torch.cat([net(vertices[i : i + 1], observed[i : i + 1]) for i in range(3)])
    oracle = torch.autograd.grad((rows * target).sum(), list(net.parameters()))
    assert torch.allclose(shared, rows, atol=1e-12)
    for got, expected in zip(grads, oracle, strict=True):
        assert torch.allclose(got, expected, rtol=1e-9, atol=1e-12)
    # rows with different templates are not shared: each row still gets its own offsets
    other = vertices.clone()
    other[1] = other[1] * 1.1
    mixed = net(other, observed)
    assert torch.allclose(mixed[1:2], net(other[1:2], observed[1:2]), atol=1e-12)
    assert torch.allclose(mixed[0:1], rows[0:1], atol=1e-12)


def test_remembered_template_features_give_the_offsets_of_a_fresh_encoding():
    """Without autograd the template's features are kept: the offsets equal, bit for bit,
    those computed with autograd on (which always encodes afresh), over categories and
    repeated calls, and an optimiser step on the encoder is seen at once."""
    torch.manual_seed(3)
    net = DeformNet(SMALL).eval()
    g = torch.Generator().manual_seed(1)
    for category in ("mug", "bowl", "mug", "laptop", "bowl"):
        vertices = template(category).vertices.float()[None]  # a new tensor every call
        observed = torch.rand(1, 256, 3, generator=g) * 0.1 + 0.5
        with torch.no_grad():
            kept = net(vertices, observed)
        fresh = net(vertices, observed).detach()  # autograd on: no cache
        assert torch.equal(kept, fresh)
    assert len(net._template_features) == 3
    vertices = template("mug").vertices.float()[None]
    with torch.no_grad():
        before = net(vertices, observed)
        next(net.template_encoder.parameters()).add_(0.05)  # an in-place update
        after = net(vertices, observed)
    assert not torch.equal(before, after)
    assert torch.equal(after, net(vertices, observed).detach())


def test_a_network_with_remembered_templates_pickles_and_gives_the_same_offsets():
    import pickle

    torch.manual_seed(4)
    net = DeformNet(SMALL).eval()
    vertices, observed = _inputs(1)
    with torch.no_grad():
        before = net(vertices, observed)  # fills the template cache
        copy = pickle.loads(pickle.dumps(net))
        assert torch.equal(copy(vertices, observed), before)
