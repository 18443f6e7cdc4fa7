"""Point-cloud primitives against brute force."""

import numpy as np
import pytest
import torch

from catpose.errors import InputError
from catpose.geometry import (
    ball_query,
    chamfer_distance,
    farthest_point_sampling,
    knn,
    nearest_neighbors,
)


def _brute_d2(a, b):
    return ((a[..., :, None, :] - b[..., None, :, :]) ** 2).sum(-1)


@pytest.mark.parametrize("max_pairs", [7, 1 << 22])
def test_knn_matches_brute_force_with_any_chunking(max_pairs):
    gen = torch.Generator().manual_seed(0)
    q = torch.randn(2, 37, 3, generator=gen, dtype=torch.float64)
    r = torch.randn(2, 53, 3, generator=gen, dtype=torch.float64)
    got = knn(q, r, k=4, max_pairs=max_pairs)
    d2 = _brute_d2(q, r)
    expected = d2.sort(-1)
    np.testing.assert_allclose(got.distances.numpy(), expected.values[..., :4].numpy(), atol=1e-12)
    np.testing.assert_array_equal(got.indices.numpy(), expected.indices[..., :4].numpy())


def test_knn_gradients_match_brute_force():
    gen = torch.Generator().manual_seed(1)
    q = torch.randn(20, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    r = torch.randn(30, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    knn(q, r, k=3).distances.sum().backward()
    q2, r2 = q.detach().clone().requires_grad_(), r.detach().clone().requires_grad_()
    _brute_d2(q2, r2).sort(-1).values[:, :3].sum().backward()
    np.testing.assert_allclose(q.grad.numpy(), q2.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(r.grad.numpy(), r2.grad.numpy(), atol=1e-12)


def test_chamfer_matches_brute_force_and_is_zero_for_identical_sets():
    gen = torch.Generator().manual_seed(2)
    a = torch.randn(3, 40, 3, generator=gen, dtype=torch.float64)
    b = torch.randn(3, 25, 3, generator=gen, dtype=torch.float64)
    d2 = _brute_d2(a, b)
    expected = d2.min(-1).values.mean(-1) + d2.min(-2).values.mean(-1)
    np.testing.assert_allclose(
        chamfer_distance(a, b, max_pairs=50).numpy(), expected.numpy(), atol=1e-12
    )
    assert float(chamfer_distance(a[0], a[0])) == 0.0
    # hand-worked: {0} vs {1, 3} on a line: a->b = 1, b->a = (1 + 9) / 2 = 5
    line_a = torch.tensor([[0.0, 0, 0]])
    line_b = torch.tensor([[1.0, 0, 0], [3.0, 0, 0]])
    assert float(chamfer_distance(line_a, line_b)) == pytest.approx(6.0)


def test_nearest_neighbors_large_cloud_in_bounded_chunks():
    gen = torch.Generator().manual_seed(3)
    q = torch.rand(3000, 3, generator=gen)
    r = torch.rand(2000, 3, generator=gen)
    got = nearest_neighbors(q, r, max_pairs=100_000)
    ref = torch.cdist(q.double(), r.double()).min(-1)
    np.testing.assert_allclose(got.distances.numpy(), (ref.values**2).numpy(), rtol=1e-4, atol=1e-7)


def _numpy_fps(points, n):
    chosen = [0]
    nearest = np.full(len(points), np.inf)
    for _ in range(n - 1):
        nearest = np.minimum(nearest, ((points - points[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(nearest)))
    return chosen


def test_farthest_point_sampling_matches_greedy_reference():
    gen = torch.Generator().manual_seed(4)
    pts = torch.randn(2, 200, 3, generator=gen, dtype=torch.float64)
    got = farthest_point_sampling(pts, 16)
    for b in range(2):
        assert got[b].tolist() == _numpy_fps(pts[b].numpy(), 16)
    assert len(set(got[0].tolist())) == 16
    g1 = farthest_point_sampling(
        pts, 8, random_start=True, generator=torch.Generator().manual_seed(9)
    )
    g2 = farthest_point_sampling(
        pts, 8, random_start=True, generator=torch.Generator().manual_seed(9)
    )
    assert torch.equal(g1, g2)


def test_ball_query_matches_brute_force_first_k_in_index_order():
    gen = torch.Generator().manual_seed(5)
    pts = torch.rand(1, 300, 3, generator=gen, dtype=torch.float64)
    centers = torch.cat([pts[:, :10], torch.full((1, 1, 3), 5.0, dtype=torch.float64)], 1)
    radius, k = 0.2, 6
    got = ball_query(centers, pts, radius, k, max_pairs=500)
    d2 = _brute_d2(centers, pts)[0].numpy()
    for i in range(10):
        inside = np.flatnonzero(d2[i] < radius**2)[:k].tolist()
        inside += [inside[0]] * (k - len(inside))
        assert got[0, i].tolist() == inside
    assert got[0, 10].tolist() == [int(d2[10].argmin())] * k  # far centre: nearest point


def test_bad_arguments_raise():
    with pytest.raises(InputError, match="k must be"):
        knn(torch.randn(5, 3), torch.randn(2, 3), k=3)
    with pytest.raises(InputError, match="empty"):
        chamfer_distance(torch.randn(5, 3), torch.zeros(0, 3))
    with pytest.raises(InputError, match="shape"):
        knn(torch.randn(5, 2), torch.randn(5, 2))


@pytest.mark.parametrize("k", [1, 8])
def test_knn_kdtree_path_matches_brute_force_above_its_threshold(k, monkeypatch):
    """Large CPU clouds search a KD-tree; neighbours, distances and gradients must be
    those of the pairwise distances (the brute-force oracle, in float64)."""
    import catpose.geometry.pointcloud as pointcloud

    gen = torch.Generator().manual_seed(11)
    q = torch.rand(3, 900, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    r = torch.rand(3, 700, 3, generator=gen, dtype=torch.float64, requires_grad=True)
    assert 900 * 700 >= pointcloud.KDTREE_MIN_PAIRS  # the default takes the KD-tree
    calls = []
    original = pointcloud._kdtree_indices
    monkeypatch.setattr(pointcloud, "_kdtree_indices", lambda *a: calls.append(1) or original(*a))
    got = knn(q, r, k=k)
    assert calls, "the KD-tree path was not taken"
    d2 = _brute_d2(q.detach(), r.detach())
    expected = d2.sort(-1)
    np.testing.assert_array_equal(got.indices.numpy(), expected.indices[..., :k].numpy())
    np.testing.assert_allclose(
        got.distances.detach().numpy(), expected.values[..., :k].numpy(), atol=1e-12
    )
    got.distances.sum().backward()
    q2, r2 = q.detach().clone().requires_grad_(), r.detach().clone().requires_grad_()
    _brute_d2(q2, r2).sort(-1).values[..., :k].sum().backward()
    np.testing.assert_allclose(q.grad.numpy(), q2.grad.numpy(), atol=1e-12)
    np.testing.assert_allclose(r.grad.numpy(), r2.grad.numpy(), atol=1e-12)


def test_chamfer_on_large_clouds_matches_brute_force(monkeypatch):
    """The stage-1 sizes (1024 surface points vs a 4096-point coarse cloud, float32):
    the KD-tree path gives the Chamfer distance of the pairwise distances."""
    gen = torch.Generator().manual_seed(12)
    a = torch.rand(2, 1024, 3, generator=gen)
    b = torch.rand(2, 4096, 3, generator=gen)
    d2 = _brute_d2(a.double(), b.double())
    expected = d2.min(-1).values.mean(-1) + d2.min(-2).values.mean(-1)
    np.testing.assert_allclose(chamfer_distance(a, b).numpy(), expected.numpy(), rtol=1e-5)


def test_knn_on_large_clouds_with_a_nan_point_does_not_raise():
    """A diverged training step may feed NaN points: the KD-tree path must not turn that
    into an exception (the trainer skips non-finite losses); finite rows stay exact."""
    gen = torch.Generator().manual_seed(13)
    q = torch.rand(1000, 3, generator=gen)
    r = torch.rand(1000, 3, generator=gen)
    q[5, 0] = float("nan")
    got = knn(q, r, k=1)
    expected = _brute_d2(q.double(), r.double()).argmin(-1)
    finite = torch.isfinite(q).all(-1)
    assert torch.equal(got.indices[finite, 0], expected[finite])
    assert not torch.isfinite(got.distances[5]).any()
