"""Umeyama against a closed-form numpy solution written independently here."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry import Similarity, umeyama


def numpy_umeyama(x, y, w):
    """Weighted Umeyama (1991), eqs. 34-42, in numpy float64."""
    w = w / w.sum()
    mx, my = w @ x, w @ y
    xc, yc = x - mx, y - my
    sigma = (w[:, None] * yc).T @ xc
    u, d, vt = np.linalg.svd(sigma)
    s_fix = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s_fix[2, 2] = -1
    r = u @ s_fix @ vt
    var = (w * (xc**2).sum(1)).sum()
    c = np.trace(np.diag(d) @ s_fix) / var
    return c, r, my - c * r @ mx


def test_recovers_a_known_similarity_exactly():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(3, 40, 3))
    truth = Similarity(
        torch.tensor([0.3, 1.0, 4.0], dtype=torch.float64),
        torch.tensor(Rotation.random(3, random_state=1).as_matrix()),
        torch.tensor(rng.normal(size=(3, 3))),
    )
    dst = truth.apply(torch.tensor(src))
    est = umeyama(torch.tensor(src), dst)
    np.testing.assert_allclose(est.matrix().numpy(), truth.matrix().numpy(), atol=1e-10)
    est32 = umeyama(torch.tensor(src, dtype=torch.float32), dst.float())
    assert est32.rotation.dtype == torch.float32
    np.testing.assert_allclose(est32.matrix().numpy(), truth.matrix().numpy(), atol=2e-5)


def test_noisy_weighted_fit_matches_closed_form_and_noise_level():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(200, 3))
    r = Rotation.random(random_state=2).as_matrix()
    y = 1.7 * x @ r.T + np.array([0.1, -0.2, 0.5]) + rng.normal(scale=0.01, size=x.shape)
    w = rng.uniform(0.1, 1.0, 200)
    est = umeyama(torch.tensor(x), torch.tensor(y), torch.tensor(w))
    c, rr, t = numpy_umeyama(x, y, w)
    np.testing.assert_allclose(est.scale.numpy(), c, atol=1e-12)
    np.testing.assert_allclose(est.rotation.numpy(), rr, atol=1e-12)
    np.testing.assert_allclose(est.translation.numpy(), t, atol=1e-12)
    assert abs(c - 1.7) < 0.01
    assert np.degrees(np.arccos((np.trace(rr @ r.T) - 1) / 2)) < 1.0


def test_zero_weight_points_are_ignored():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(30, 3))
    truth_r = Rotation.random(random_state=3).as_matrix()
    y = x @ truth_r.T
    y[:10] += rng.normal(scale=5.0, size=(10, 3))  # outliers
    w = np.ones(30)
    w[:10] = 0
    est = umeyama(torch.tensor(x), torch.tensor(y), torch.tensor(w))
    np.testing.assert_allclose(est.rotation.numpy(), truth_r, atol=1e-10)


def test_reflection_is_never_returned():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(50, 3))
    mirror = np.diag([1.0, 1.0, -1.0])
    est = umeyama(torch.tensor(x), torch.tensor(x @ mirror.T))
    assert abs(float(torch.linalg.det(est.rotation)) - 1.0) < 1e-12
    c, r, _ = numpy_umeyama(x, x @ mirror.T, np.ones(50))
    np.testing.assert_allclose(est.rotation.numpy(), r, atol=1e-10)
    np.testing.assert_allclose(est.scale.numpy(), c, atol=1e-10)


@pytest.mark.parametrize("symmetric_scale", [False, True])
def test_gradcheck_in_src_dst_and_weights(symmetric_scale):
    gen = torch.Generator().manual_seed(0)
    src = torch.randn(8, 3, dtype=torch.float64, generator=gen, requires_grad=True)
    rotation = torch.tensor(Rotation.random(random_state=4).as_matrix())
    noise = 0.05 * torch.randn(8, 3, dtype=torch.float64, generator=gen)
    dst = (src.detach() @ rotation.T * 1.3 + noise).requires_grad_()
    w = torch.rand(8, dtype=torch.float64, generator=gen).add(0.2).requires_grad_()

    def fit(s, d, ww):
        sim = umeyama(s, d, ww, symmetric_scale=symmetric_scale)
        return sim.scale, sim.rotation, sim.translation

    assert torch.autograd.gradcheck(fit, (src, dst, w))


def test_degenerate_inputs_raise_clear_errors():
    with pytest.raises(DegenerateInputError, match="at least 3"):
        umeyama(torch.randn(2, 3), torch.randn(2, 3))
    line = torch.linspace(0, 1, 10)[:, None] * torch.tensor([[1.0, 2.0, 3.0]])
    with pytest.raises(DegenerateInputError, match="collinear"):
        umeyama(line, line + 1)
    w = torch.zeros(10)
    w[:2] = 1
    with pytest.raises(DegenerateInputError):
        umeyama(torch.randn(10, 3), torch.randn(10, 3), w)
    with pytest.raises(InputError, match="same shape"):
        umeyama(torch.randn(10, 3), torch.randn(9, 3))
    with pytest.raises(InputError, match="non-negative"):
        umeyama(torch.randn(10, 3), torch.randn(10, 3), -torch.ones(10))


def _best_angle_about(axis, x, y, w, scale):
    """Brute force: the angle about ``axis`` minimising the weighted residual (scipy)."""
    from scipy.optimize import minimize_scalar

    w = w / w.sum()
    xc, yc = x - w @ x, y - w @ y

    def cost(angle):
        r = Rotation.from_rotvec(axis * angle).as_matrix()
        return float((w * ((yc - scale(r) * xc @ r.T) ** 2).sum(1)).sum())

    grid = np.linspace(-np.pi, np.pi, 721)
    start = grid[int(np.argmin([cost(a) for a in grid]))]
    return minimize_scalar(cost, bounds=(start - 0.01, start + 0.01), method="bounded").x


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotation_about_an_axis_recovers_a_known_turn_and_scale(seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    src = rng.normal(size=(30, 3))
    r = Rotation.from_rotvec(axis * rng.uniform(-3, 3)).as_matrix()
    dst = 0.7 * src @ r.T + rng.normal(size=3)
    fit = umeyama(torch.tensor(src), torch.tensor(dst), axis=torch.tensor(axis))
    np.testing.assert_allclose(fit.rotation.numpy(), r, atol=1e-10)
    np.testing.assert_allclose(float(fit.scale), 0.7, atol=1e-10)
    np.testing.assert_allclose(fit.apply(torch.tensor(src)).numpy(), dst, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rotation_about_an_axis_is_the_best_turn_when_the_truth_is_not_one(seed):
    rng = np.random.default_rng(seed)
    axis = np.array([0.0, 1.0, 0.0]) + 0.3 * rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    src, w = rng.normal(size=(40, 3)), rng.uniform(0.2, 1.0, 40)
    dst = src @ Rotation.random(random_state=seed).as_matrix().T + 0.1 * rng.normal(size=(40, 3))
    fit = umeyama(torch.tensor(src), torch.tensor(dst), torch.tensor(w), estimate_scale=False,
                  axis=torch.tensor(axis))  # fmt: skip
    r = fit.rotation.numpy()
    rotvec = Rotation.from_matrix(r).as_rotvec()
    angle = np.linalg.norm(rotvec)
    if angle > 1e-9:  # the fitted rotation is about the axis
        np.testing.assert_allclose(np.abs(rotvec / angle @ axis), 1.0, atol=1e-9)
    expected = _best_angle_about(axis, src, dst, w, lambda _: 1.0)
    expected_r = Rotation.from_rotvec(axis * expected).as_matrix()
    np.testing.assert_allclose(r, expected_r, atol=1e-5)
    # the translation is the weighted least-squares one for that rotation
    wn = w / w.sum()
    np.testing.assert_allclose(fit.translation.numpy(), wn @ dst - r @ (wn @ src), atol=1e-9)


def test_rotation_about_a_zero_axis_is_refused():
    x = torch.randn(5, 3, dtype=torch.float64)
    with pytest.raises(InputError, match="axis"):
        umeyama(x, x, axis=torch.zeros(3, dtype=torch.float64))
    with pytest.raises(InputError, match="axis"):
        umeyama(x, x, axis=torch.ones(2, dtype=torch.float64))


def _spread_ratio(x, y, w):
    """Horn's symmetric scale, written out in numpy: sqrt(sum w|yc|^2 / sum w|xc|^2)."""
    w = w / w.sum()
    xc, yc = x - w @ x, y - w @ y
    return np.sqrt((w * (yc**2).sum(1)).sum() / (w * (xc**2).sum(1)).sum())


@pytest.mark.parametrize("axis", [None, np.array([0.0, 1.0, 0.0])])
def test_symmetric_scale_is_the_ratio_of_spreads_with_the_same_rotation(axis):
    rng = np.random.default_rng(11)
    x = rng.normal(size=(120, 3))
    r = Rotation.from_rotvec([0.0, 0.8, 0.0]).as_matrix() if axis is not None else None
    r = Rotation.random(random_state=3).as_matrix() if r is None else r
    y = 0.6 * x @ r.T + np.array([0.2, 0.0, 1.1]) + rng.normal(scale=0.05, size=x.shape)
    w = rng.uniform(0.1, 1.0, 120)
    ax = None if axis is None else torch.tensor(axis)
    args = (torch.tensor(x), torch.tensor(y), torch.tensor(w))
    plain = umeyama(*args, axis=ax)
    symmetric = umeyama(*args, axis=ax, symmetric_scale=True)
    np.testing.assert_allclose(float(symmetric.scale), _spread_ratio(x, y, w), rtol=1e-12)
    np.testing.assert_allclose(symmetric.rotation.numpy(), plain.rotation.numpy(), atol=1e-12)
    wn = w / w.sum()
    expected_t = wn @ y - float(symmetric.scale) * symmetric.rotation.numpy() @ (wn @ x)
    np.testing.assert_allclose(symmetric.translation.numpy(), expected_t, atol=1e-12)
    # Cauchy-Schwarz: the least-squares scale is never above the ratio of spreads
    assert float(plain.scale) < float(symmetric.scale)


def test_symmetric_scale_is_not_shrunk_by_pairs_matched_to_the_wrong_point():
    """Half the pairs swapped among themselves (each matched to another point of the
    same cloud): the clouds' spreads are unchanged, so the symmetric scale is still the
    true one, while the least-squares slope falls towards half of it."""
    rng = np.random.default_rng(2)
    x = rng.normal(size=(400, 3))
    r = Rotation.random(random_state=7).as_matrix()
    y = 1.4 * x @ r.T + np.array([0.0, 0.3, 2.0])
    swapped = rng.permutation(200)
    y[:200] = y[swapped]
    exact = umeyama(torch.tensor(x[200:]), torch.tensor(y[200:]))  # the clean half
    np.testing.assert_allclose(float(exact.scale), 1.4, rtol=1e-12)
    plain = umeyama(torch.tensor(x), torch.tensor(y))
    symmetric = umeyama(torch.tensor(x), torch.tensor(y), symmetric_scale=True)
    assert float(plain.scale) < 0.8 * 1.4
    np.testing.assert_allclose(float(symmetric.scale), 1.4, rtol=1e-12)
    np.testing.assert_allclose(
        float(symmetric.scale), _spread_ratio(x, y, np.ones(400)), rtol=1e-12
    )
