"""Similarity transforms against plain 4x4 matrix algebra in numpy."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.errors import InputError
from catpose.geometry import Similarity


def _random_similarity(batch, seed, dtype=torch.float64):
    rng = np.random.default_rng(seed)
    rot = Rotation.random(batch, random_state=seed).as_matrix()
    return Similarity(
        torch.tensor(rng.uniform(0.1, 3.0, batch), dtype=dtype),
        torch.tensor(rot, dtype=dtype),
        torch.tensor(rng.normal(size=(batch, 3)), dtype=dtype),
    )


def _numpy_matrix(sim):
    s, r, t = sim.scale.numpy(), sim.rotation.numpy(), sim.translation.numpy()
    out = np.zeros(s.shape + (4, 4))
    out[..., :3, :3] = s[..., None, None] * r
    out[..., :3, 3] = t
    out[..., 3, 3] = 1
    return out


def test_apply_matches_homogeneous_matrix():
    sim = _random_similarity(5, 0)
    points = torch.randn(5, 20, 3, dtype=torch.float64)
    homog = np.concatenate([points.numpy(), np.ones((5, 20, 1))], -1)
    expected = np.einsum("bij,bnj->bni", _numpy_matrix(sim), homog)[..., :3]
    np.testing.assert_allclose(sim.apply(points).numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(sim.matrix().numpy(), _numpy_matrix(sim), atol=1e-14)


def test_compose_and_inverse_match_matrix_products():
    a, b = _random_similarity(4, 1), _random_similarity(4, 2)
    np.testing.assert_allclose(
        a.compose(b).matrix().numpy(), _numpy_matrix(a) @ _numpy_matrix(b), atol=1e-12
    )
    np.testing.assert_allclose(
        a.inverse().matrix().numpy(), np.linalg.inv(_numpy_matrix(a)), atol=1e-10
    )


def test_from_matrix_recovers_parts_and_rejects_non_similarities():
    sim = _random_similarity(3, 3)
    back = Similarity.from_matrix(sim.matrix())
    for got, want in zip(back[0:3].__dict__.values(), sim.__dict__.values(), strict=True):
        np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-12)
    bad = sim.matrix().clone()
    bad[0, 0, 0] *= 2.0
    with pytest.raises(InputError, match="uniform scale"):
        Similarity.from_matrix(bad)
    mirror = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=torch.float64))
    with pytest.raises(InputError, match="determinant"):
        Similarity.from_matrix(mirror)


def test_mismatched_parts_are_rejected():
    with pytest.raises(InputError, match="batch shape"):
        Similarity(torch.ones(2), torch.eye(3).expand(3, 3, 3), torch.zeros(3, 3))
