"""3DGCN layers: brute-force reference for the convolutions, invariances, determinism."""

import math

import torch

from catpose.models.gcn3d import (
    GCN3DEncoder,
    GraphConv,
    GraphMaxPool,
    SurfaceConv,
    neighbour_directions,
    neighbour_indices,
)


def _cloud(n=200, seed=0):
    return torch.rand(1, n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_neighbours_match_brute_force_and_exclude_the_point():
    points = _cloud(50)
    nbr = neighbour_indices(points, 5)[0]
    distances = torch.cdist(points[0], points[0])
    for i in range(50):
        order = [j for j in distances[i].argsort().tolist() if j != i][:5]
        assert sorted(nbr[i].tolist()) == sorted(order)


def test_graph_conv_matches_a_loop_over_points_and_supports():
    torch.manual_seed(1)
    points = _cloud(30)
    nbr = neighbour_indices(points, 4)
    dirs = neighbour_directions(points, nbr)
    features = torch.randn(1, 30, 5, dtype=torch.float64)
    conv = GraphConv(5, 3, supports=2).double().requires_grad_(False)
    out = conv(features, nbr, dirs)[0]
    w, bias = conv.linear.weight, conv.linear.bias
    supports = conv.support.directions / conv.support.directions.norm(dim=0)
    for i in range(30):
        expected = w[:3] @ features[0, i] + bias[:3]
        for s in range(2):
            for c in range(3):
                column = s * 3 + c
                best = -math.inf
                for j in nbr[0, i].tolist():
                    d = points[0, j] - points[0, i]
                    d = d / d.norm()
                    theta = max(float(d @ supports[:, column]), 0.0)
                    value = float(w[3 + column] @ features[0, j] + bias[3 + column])
                    best = max(best, theta * value)
                expected[c] += best
        assert torch.allclose(out[i], expected, atol=1e-10)


def test_surface_conv_is_the_summed_max_cosine():
    torch.manual_seed(2)
    points = _cloud(20)
    nbr = neighbour_indices(points, 3)
    dirs = neighbour_directions(points, nbr)
    conv = SurfaceConv(4, supports=3).double().requires_grad_(False)
    out = conv(dirs)[0]
    supports = conv.support.directions / conv.support.directions.norm(dim=0)
    cos = (dirs[0] @ supports).clamp_min(0).amax(dim=1)  # (N, S*K)
    assert torch.allclose(out, cos.reshape(20, 3, 4).sum(1))


def test_encoder_is_shift_and_scale_invariant_but_not_rotation_invariant():
    torch.manual_seed(3)
    encoder = GCN3DEncoder((8, 8, 16, 16, 32), neighbours=6).double()
    points = _cloud(256)
    base = encoder(points)
    moved = encoder(points * 4.2 + torch.tensor([0.3, -5.0, 2.0], dtype=torch.float64))
    for a, b in zip(base.layers, moved.layers, strict=True):
        assert torch.allclose(a, b, atol=1e-9)
    assert [p.shape[1] for p in base.points] == [256, 256, 64, 64, 16]
    turn = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    rotated = encoder(points @ turn.T)
    assert not torch.allclose(base.global_feature, rotated.global_feature, atol=1e-3)


def test_pooling_is_a_neighbourhood_max_with_a_seeded_subset():
    points = _cloud(40)
    features = torch.randn(1, 40, 2, dtype=torch.float64)
    pool = GraphMaxPool(rate=4, neighbours=3, seed=7)
    kept_points, pooled, kept = pool(points, features)
    again = GraphMaxPool(rate=4, neighbours=3, seed=7)(points * 2 + 1, features)[2]
    assert torch.equal(kept, again) and kept.numel() == 10 and kept.unique().numel() == 10
    nbr = neighbour_indices(points, 3)[0]
    for row, i in enumerate(kept.tolist()):
        expected = torch.stack([features[0, i], *features[0, nbr[i]]]).amax(0)
        assert torch.equal(pooled[0, row], expected)
        assert torch.equal(kept_points[0, row], points[0, i])


def test_remembered_neighbours_equal_a_fresh_search_in_any_batch(monkeypatch):
    """Neighbour lists are remembered per cloud by content: a batch mixing remembered
    and new clouds, a repeated call and a cloud changed in place must all give what a
    brute-force search gives, and the memory stays within its element bound."""
    from catpose.cache import BoundedCache
    from catpose.models import gcn3d

    cache = BoundedCache(3 * 512 * 10, torch.Tensor.numel)
    monkeypatch.setattr(gcn3d, "_NEIGHBOURS", cache)

    def brute(cloud, k):
        distances = torch.cdist(cloud, cloud)
        distances.fill_diagonal_(math.inf)
        return distances.topk(k, largest=False).indices.sort(-1).values

    clouds = torch.cat([_cloud(512, seed) for seed in range(5)])  # 512 points: KD-tree path
    first = neighbour_indices(clouds[:2], 10)
    mixed = neighbour_indices(clouds[[1, 3, 0]], 10)
    again = neighbour_indices(clouds[[1, 3, 0]], 10)
    for got, rows in ((first, [0, 1]), (mixed, [1, 3, 0]), (again, [1, 3, 0])):
        for out, row in zip(got, rows, strict=True):
            assert torch.equal(out.sort(-1).values, brute(clouds[row], 10))
    assert torch.equal(mixed, again) and mixed.dtype == torch.int64
    assert cache.total <= cache.capacity and len(cache) == 3
    changed = clouds[:1].clone()
    changed[0, :100] += 0.05  # same tensor shape, other contents: searched again
    assert torch.equal(neighbour_indices(changed, 10)[0].sort(-1).values, brute(changed[0], 10))
