"""PointNet++: shapes, exact translation invariance, interpolation by hand."""

import torch

from catpose.models import PointNet2, PointNet2Config
from catpose.models.pointnet2 import FeaturePropagation


def test_per_point_features_are_translation_invariant_and_shaped():
    torch.manual_seed(0)
    net = PointNet2(PointNet2Config(centres=(64, 16), groups=(16, 8))).double().eval()
    points = torch.rand(2, 300, 3, dtype=torch.float64)
    features, global_feature = net(points)
    assert features.shape == (2, 300, net.out_channels) and global_feature.shape[0] == 2
    shifted, _ = net(points + torch.tensor([3.0, -1.0, 0.5], dtype=torch.float64))
    assert torch.allclose(features, shifted, atol=1e-9)
    assert not torch.allclose(features[0], features[1])


def test_feature_propagation_interpolates_by_inverse_distance():
    fp = FeaturePropagation(1, (1,))
    coarse = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [9, 9, 9]]])
    values = torch.tensor([[[1.0], [2.0], [4.0], [100.0]]])
    fine = torch.tensor([[[0.25, 0.5, 0.0]]])
    d = torch.tensor([0.25**2 + 0.5**2, 0.75**2 + 0.5**2, 0.25**2 + 1.5**2])
    w = (1 / d) / (1 / d).sum()
    captured = {}
    fp.mlp.register_forward_hook(lambda module, inputs, output: captured.setdefault("x", inputs[0]))
    fp(fine, coarse, None, values)
    assert torch.allclose(
        captured["x"][0, 0, 0], (w * torch.tensor([1.0, 2.0, 4.0])).sum(), atol=1e-5
    )
