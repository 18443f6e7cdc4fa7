"""RegistrationNet: oracle features recover a known similarity; ratio test, top-K and
group selection on hand-built cases; shapes, determinism, gradients."""

import pytest
import torch

from catpose.geometry import random_rotations
from catpose.models import (
    PointNet2Config,
    RegistrationConfig,
    RegistrationNet,
    fit_groups,
    match_features,
    register_from_features,
)

SMALL = RegistrationConfig(
    backbone=PointNet2Config(
        centres=(64, 16),
        radii=(0.15, 0.3),
        groups=(16, 16),
        widths=((16, 16), (32,), (64,)),
        propagation=((32,), (32,), (32,)),
    ),
    feature_dim=32,
    mesh_points=256,
    observed_points=256,
    k=100,
    train_groups=10,
    train_group_size=10,
    test_groups=20,
    test_group_size=4,
)


def _true_similarity(seed=0):
    g = torch.Generator().manual_seed(seed)
    rotation = random_rotations(1, generator=g, dtype=torch.float64)[0]
    return 0.23, rotation, torch.tensor([0.05, -0.1, 0.8], dtype=torch.float64)


def test_oracle_features_recover_a_known_similarity():
    g = torch.Generator().manual_seed(0)
    m, n = 300, 250
    mesh = torch.rand(2, m, 3, generator=g, dtype=torch.float64) - 0.5
    perm = torch.stack([torch.randperm(m, generator=g)[:n] for _ in range(2)])
    s, rotation, t = _true_similarity()
    observed = s * torch.gather(mesh, 1, perm[..., None].expand(-1, -1, 3)) @ rotation.T + t
    eye = torch.eye(m, dtype=torch.float64)
    mesh_features = eye.expand(2, m, m)
    observed_features = eye[perm]  # observed point j carries the one-hot of its source
    result = register_from_features(
        mesh,
        observed,
        mesh_features,
        observed_features,
        k=200,
        groups=100,
        group_size=4,
        generator=torch.Generator().manual_seed(1),
    )
    assert torch.allclose(
        result.similarity.scale, torch.full((2,), s, dtype=torch.float64), atol=1e-5
    )
    assert torch.allclose(result.similarity.rotation, rotation.expand(2, 3, 3), atol=1e-5)
    assert torch.allclose(result.similarity.translation, t.expand(2, 3), atol=1e-5)
    assert torch.all(result.weights == 1)  # matched: D1 = 0, D2 = 1
    src_index = result.matches.mesh_indices
    assert torch.equal(torch.gather(perm, 1, result.matches.observed_indices), src_index)


def test_ratio_test_weights_and_top_k_by_hand():
    c, s = 0.5, 3**0.5 / 2
    mesh = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]], dtype=torch.float64)
    observed = torch.tensor([[[1.0, 0.0], [c, s], [0.0, -1.0]]], dtype=torch.float64)
    # cosine distances: row a (0, .5, 1), row b (1, 1 - s, 2), row c (2, 1.5, 1)
    full = match_features(mesh, observed, k=3)
    assert full.mesh_indices.tolist() == [[0, 1, 2]]
    assert full.observed_indices.tolist() == [[0, 1, 2]]
    expected = torch.tensor(
        [[1.0 - 0.0 / 0.5, 1.0 - (1 - s) / 1.0, 1.0 - 1.0 / 1.5]], dtype=torch.float64
    )
    assert torch.allclose(full.weights, expected)
    top = match_features(mesh, observed, k=2)
    assert top.mesh_indices.tolist() == [[0, 1]] and torch.allclose(top.weights, expected[:, :2])
    with pytest.raises(ValueError, match="K must be"):
        match_features(mesh, observed, k=4)


def test_group_selection_picks_an_uncorrupted_group():
    g = torch.Generator().manual_seed(3)
    k = 40
    src = torch.rand(1, k, 3, generator=g, dtype=torch.float64)
    s, rotation, t = _true_similarity(1)
    dst = s * src @ rotation.T + t
    outliers = torch.tensor([1, 3, 6, 9, 14, 18, 22, 25, 27, 31, 33, 38])
    dst[0, outliers] += torch.rand(12, 3, generator=g, dtype=torch.float64) * 0.5 + 0.2
    weights = torch.ones(1, k, dtype=torch.float64)
    fit = fit_groups(
        src, dst, weights, groups=10, group_size=4, generator=torch.Generator().manual_seed(5)
    )
    corrupted = torch.isin(fit.members[0], outliers).any(dim=-1)
    assert corrupted.sum() >= 6  # most groups hold an outlier
    assert not corrupted[fit.best_group[0]]
    assert torch.allclose(fit.similarity.rotation[0], rotation, atol=1e-8)
    assert torch.allclose(fit.similarity.scale[0], torch.tensor(s, dtype=torch.float64))
    assert (
        torch.isfinite(fit.group_losses).all() and fit.group_losses[0].argmin() == fit.best_group[0]
    )


def test_consensus_selection_with_noisy_inliers_refits_on_all_inliers():
    g = torch.Generator().manual_seed(8)
    k = 60
    src = torch.rand(2, k, 3, generator=g, dtype=torch.float64)
    s, rotation, t = _true_similarity(2)
    clean = s * src @ rotation.T + t
    noise = 0.004 * torch.randn(2, k, 3, generator=g, dtype=torch.float64)
    dst = clean + noise
    outliers = torch.arange(0, k, 3)  # a third of the pairs
    dst[:, outliers] += (
        torch.rand(2, len(outliers), 3, generator=g, dtype=torch.float64) * 0.4 + 0.1
    )
    weights = torch.ones(2, k, dtype=torch.float64)
    fit = fit_groups(src, dst, weights, 40, 4, torch.Generator().manual_seed(1), consensus=0.1)
    # oracle: weighted Procrustes (scipy-free: the closed form of umeyama) on the true inliers
    from catpose.geometry import umeyama

    inlier = torch.ones(k, dtype=torch.bool)
    inlier[outliers] = False
    oracle = umeyama(src[:, inlier], dst[:, inlier])
    assert torch.allclose(fit.similarity.rotation, oracle.rotation, atol=1e-9)
    assert torch.allclose(fit.similarity.scale, oracle.scale, atol=1e-9)
    # the paper's selection keeps a 4-pair fit, which the noise pulls further off
    paper = fit_groups(src, dst, weights, 40, 4, torch.Generator().manual_seed(1))
    from catpose.geometry import geodesic_angle

    err_consensus = geodesic_angle(fit.similarity.rotation, rotation[None]).max()
    err_paper = geodesic_angle(paper.similarity.rotation, rotation[None]).max()
    assert err_consensus < err_paper


def test_symmetric_refit_takes_the_ratio_of_the_inliers_spreads():
    """The same inliers as the least-squares refit (the chosen group's), the same
    rotation, and the scale of their spreads, written out here."""
    g = torch.Generator().manual_seed(9)
    k = 60
    src = torch.rand(1, k, 3, generator=g, dtype=torch.float64)
    s, rotation, t = _true_similarity(3)
    dst = s * src @ rotation.T + t + 0.003 * torch.randn(1, k, 3, generator=g, dtype=torch.float64)
    outliers = torch.arange(0, k, 4)
    dst[:, outliers] += 0.3
    weights = torch.rand(1, k, generator=g, dtype=torch.float64) + 0.5
    kwargs = dict(generator=torch.Generator().manual_seed(2), consensus=0.15)
    plain = fit_groups(src, dst, weights, 40, 4, **kwargs)
    kwargs["generator"] = torch.Generator().manual_seed(2)
    symmetric = fit_groups(src, dst, weights, 40, 4, symmetric_refit=True, **kwargs)
    assert torch.equal(plain.best_group, symmetric.best_group)
    assert torch.allclose(plain.similarity.rotation, symmetric.similarity.rotation, atol=1e-12)
    inlier = torch.ones(k, dtype=torch.bool)
    inlier[outliers] = False
    w = weights[0, inlier] / weights[0, inlier].sum()
    x, y = src[0, inlier], dst[0, inlier]
    xc, yc = x - w @ x, y - w @ y
    spread = ((w * (yc**2).sum(1)).sum() / (w * (xc**2).sum(1)).sum()).sqrt()
    assert torch.allclose(symmetric.similarity.scale[0], spread, rtol=1e-10)
    assert float(plain.similarity.scale[0]) < float(spread)  # Cauchy-Schwarz


def test_network_refits_with_the_configured_scale():
    from dataclasses import replace

    torch.manual_seed(0)
    nets = {
        scale: RegistrationNet(replace(SMALL, test_consensus=0.2, test_refit_scale=scale)).eval()
        for scale in ("least_squares", "symmetric")
    }
    nets["symmetric"].load_state_dict(nets["least_squares"].state_dict())
    g = torch.Generator().manual_seed(3)
    mesh = torch.rand(2, 256, 3, generator=g) - 0.5
    observed = 0.2 * torch.rand(2, 200, 3, generator=g) + torch.tensor([0.0, 0.0, 0.7])
    with torch.no_grad():
        fits = {k: net(mesh, observed).similarity for k, net in nets.items()}
    plain, symmetric = fits["least_squares"], fits["symmetric"]
    assert torch.allclose(plain.rotation, symmetric.rotation, atol=1e-5)
    assert bool((symmetric.scale > plain.scale * (1 + 1e-4)).all())


def test_unknown_refit_scale_is_a_config_error():
    from dataclasses import replace

    from catpose.errors import ConfigError

    with pytest.raises(ConfigError, match="test_refit_scale"):
        RegistrationNet(replace(SMALL, test_refit_scale="median"))


def test_rotations_are_proper_even_for_mirrored_correspondences():
    g = torch.Generator().manual_seed(4)
    src = torch.rand(2, 30, 3, generator=g, dtype=torch.float64)
    dst = src * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)  # a reflection
    fit = fit_groups(src, dst, torch.ones(2, 30, dtype=torch.float64), 5, 6, generator=g)
    assert torch.allclose(
        torch.linalg.det(fit.similarity.rotation), torch.ones(2, dtype=torch.float64)
    )


@pytest.mark.parametrize("batch", [1, 3])
def test_network_shapes_determinism_and_proper_rotations(batch):
    torch.manual_seed(0)
    net = RegistrationNet(SMALL).eval()
    g = torch.Generator().manual_seed(batch)
    mesh = torch.rand(batch, 256, 3, generator=g) - 0.5
    observed = 0.2 * torch.rand(batch, 200, 3, generator=g) + torch.tensor([0.0, 0.0, 0.7])
    with torch.no_grad():
        first, second = net(mesh, observed), net(mesh, observed)
    assert first.similarity.batch_shape == (batch,)
    assert first.mesh_points.shape == (batch, 100, 3) and first.weights.shape == (batch, 100)
    assert first.group_losses.shape == (batch, 20)
    assert torch.equal(first.similarity.rotation, second.similarity.rotation)
    det = torch.linalg.det(first.similarity.rotation.double())
    assert torch.allclose(det, torch.ones(batch, dtype=torch.float64), atol=1e-5)
    net.train()
    assert net(mesh, observed).group_losses.shape == (batch, 10)  # training G


def test_every_parameter_receives_gradient_from_the_correspondence_loss():
    torch.manual_seed(1)
    net = RegistrationNet(SMALL).train()
    g = torch.Generator().manual_seed(2)
    mesh = torch.rand(2, 256, 3, generator=g) - 0.5
    observed = 0.2 * torch.rand(2, 256, 3, generator=g) + 0.6
    out = net(mesh, observed)
    moved = out.similarity.apply(out.mesh_points)
    loss = (out.weights * ((moved - out.observed_points) ** 2).sum(-1)).mean()
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing


def test_degenerate_groups_cannot_win():
    g = torch.Generator().manual_seed(6)
    s, rotation, t = _true_similarity(2)
    line = torch.linspace(0, 1, 8, dtype=torch.float64)[None, :, None] * torch.tensor([1.0, 2, 3])
    good = torch.rand(1, 8, 3, generator=g, dtype=torch.float64)
    weights = torch.ones(1, 8, dtype=torch.float64)
    # collinear pairs are fit exactly by a whole family of poses: no group of them may win
    dst = s * line @ rotation.T + t
    fit = fit_groups(line, dst, weights, groups=3, group_size=8, generator=g)
    assert torch.isinf(fit.group_losses).all() and not fit.valid.any()
    # coincident targets (every point matched to one observed point) fit scale 0
    fit = fit_groups(good, t.expand(1, 8, 3).clone(), weights, groups=3, group_size=8, generator=g)
    assert torch.isinf(fit.group_losses).all() and not fit.valid.any()
    fit = fit_groups(good, s * good @ rotation.T + t, weights, groups=3, group_size=8, generator=g)
    assert fit.valid.all() and torch.allclose(fit.similarity.rotation[0], rotation)


def test_bidirectional_one_to_one_matching_by_hand():
    # mesh points a, b are both nearest to observed 0 (a hub); observed 1 is nearest to b
    mesh = torch.tensor([[[1.0, 0.0], [0.8, 0.6]]], dtype=torch.float64)
    observed = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]], dtype=torch.float64)
    d = 1.0 - mesh[0] @ observed[0].T  # (2, 3) cosine distances
    plain = match_features(mesh, observed, k=2)
    assert plain.observed_indices.tolist() == [[0, 0]]  # both pairs on the hub
    distinct = match_features(mesh, observed, k=2, one_to_one=True)
    assert sorted(distinct.observed_indices[0].tolist()) == [0, 0]  # only one target exists
    both = match_features(mesh, observed, k=3, bidirectional=True, one_to_one=True)
    pairs = list(zip(both.mesh_indices[0].tolist(), both.observed_indices[0].tolist(), strict=True))
    # mesh side (2 pairs): a->0 (w 1), b->0 (w 1 - d[1,0]/d[1,1]); observed side (1 pair): the
    # best of 0->a, 1->b, 2->b by ratio over the mesh points
    side = {0: 1 - d[0, 0] / d[1, 0], 1: 1 - d[1, 1] / d[0, 1], 2: 1 - d[1, 2] / d[0, 2]}
    best = max(side, key=lambda j: float(side[j]))
    expected = sorted([(0, 0), (1, 0), (int(d[:, best].argmin()), best)])
    assert sorted(pairs) == expected
    assert torch.all(both.weights[0, :-1] >= both.weights[0, 1:])  # sorted by weight
    with pytest.raises(ValueError, match="K must be"):
        match_features(mesh, observed, k=6, bidirectional=True)
