"""ADD / ADD-S / AUC and the shape Chamfer, by hand and against brute force."""

import numpy as np
import pytest
import torch

from catpose.eval.add_metrics import add, add_s, auc
from catpose.eval.shape_metrics import shape_chamfer
from catpose.geometry import TriangleMesh


def test_add_of_a_pure_translation_and_add_s_of_a_symmetric_swap():
    points = np.random.default_rng(0).normal(size=(200, 3))
    truth = np.eye(4)
    moved = np.eye(4)
    moved[:3, 3] = [0.03, 0.0, 0.04]
    assert add(points, moved, truth) == pytest.approx(0.05)
    # a 180-degree turn about z maps a z-symmetric set onto itself: ADD large, ADD-S zero
    turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    z_symmetric = np.concatenate([points, points * [-1, -1, 1]])
    assert add_s(z_symmetric, turn, truth) == pytest.approx(0.0, abs=1e-12)
    assert add(z_symmetric, turn, truth) > 0.5
    brute = np.mean(
        [
            np.min(np.linalg.norm(z_symmetric @ turn[:3, :3].T + [0.01, 0, 0] - q, axis=1))
            for q in z_symmetric
        ]
    )
    shifted = turn.copy()
    shifted[:3, 3] = [0.01, 0, 0]
    assert add_s(z_symmetric, shifted, truth) == pytest.approx(brute)


def test_auc_by_hand():
    # errors 0 and 0.05: accuracy 0.5 on [0, 0.05) then 1 -> area 0.5*0.05 + 1*0.05 = 0.075
    assert auc([0.0, 0.05]) == pytest.approx(75.0, abs=0.1)
    assert auc([0.2, 0.3]) == 0.0 and auc([0.0]) == pytest.approx(100.0)


def test_shape_chamfer_is_zero_for_the_same_mesh_and_grows_with_offset():
    vertices = (
        torch.tensor([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=torch.float64) - 0.25
    )
    faces = torch.tensor([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    mesh = TriangleMesh(vertices, faces)
    same = shape_chamfer(mesh, mesh, points=2048)
    offset = shape_chamfer(
        TriangleMesh(vertices + torch.tensor([0.1, 0, 0], dtype=torch.float64), faces),
        mesh,
        points=2048,
    )
    assert same < 2.0  # sampling noise only (x1e-3)
    assert offset > same + 3.0  # a 0.1 shift of a unit tetrahedron (faces along x stay close)
