"""The consistency score: hand-worked cases, a KD-tree oracle, and right vs wrong poses of
an asymmetric mesh observed by trimesh ray casting (independent of catpose's renderers)."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from catpose.errors import InputError
from catpose.eval.ranking import roc_auc
from catpose.refine import consistency


def _t(a):
    return torch.tensor(np.asarray(a, dtype=np.float64))


def test_hand_worked_cases():
    square = _t([[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1], [0.1, 0.1, 1]])
    far = square + _t([0, 0, 1.0])
    assert consistency(square, square, 1.0) == (1.0, 1.0, 1.0)
    assert consistency(far, square, 1.0) == (0.0, 0.0, 0.0)
    # half of each side has a partner: precision 1/2, recall 1/2 -> F 1/2
    half = torch.cat([square[:2], far[2:]])
    assert consistency(half, square, 1.0) == pytest.approx((0.5, 0.5, 0.5))
    # the render shows the observation and as much again: precision 1, recall 1/2 -> 2/3
    more = torch.cat([square, far])
    assert consistency(more, square, 1.0) == pytest.approx((2 / 3, 1.0, 0.5))
    # nothing visible scores 0
    assert consistency(square[:0], square, 1.0) == (0.0, 0.0, 0.0)


def test_inlier_fractions_match_a_kd_tree():
    rng = np.random.default_rng(0)
    for trial in range(5):
        visible = rng.normal(size=(300 + 10 * trial, 3)) * 0.05
        observed = visible[:200] + rng.normal(size=(200, 3)) * 0.004
        observed = np.concatenate([observed, rng.normal(size=(50, 3)) * 0.05 + 0.1])
        diagonal, tolerance = 0.2, 0.03
        radius = tolerance * diagonal
        precision = np.mean(cKDTree(visible).query(observed)[0] <= radius)
        recall = np.mean(cKDTree(observed).query(visible)[0] <= radius)
        got = consistency(_t(visible), _t(observed), diagonal, tolerance)
        assert got.precision == pytest.approx(precision, abs=1e-12)
        assert got.recall == pytest.approx(recall, abs=1e-12)
        assert got.score == pytest.approx(2 * precision * recall / (precision + recall))


def test_the_tolerance_is_relative_to_the_object_size():
    rng = np.random.default_rng(1)
    visible = _t(rng.normal(size=(200, 3)) * 0.05)
    observed = visible + _t(rng.normal(size=(200, 3)) * 0.005)
    small = consistency(visible, observed, 0.2)
    large = consistency(visible * 10, observed * 10, 2.0)
    assert small == pytest.approx(large)
    assert 0.0 < small.score < 1.0


def test_bad_input_is_named():
    points = _t([[0, 0, 1.0]])
    with pytest.raises(InputError, match="observed"):
        consistency(points, points[:0], 1.0)
    with pytest.raises(InputError, match="positive"):
        consistency(points, points, 0.0)
    with pytest.raises(InputError, match="positive"):
        consistency(points, points, 1.0, tolerance=-0.1)


def _seen_points(mesh: trimesh.Trimesh, rotation, translation, scale, offset=0.5, size=(96, 72)):
    """First hits of rays from a pinhole camera at the origin (+z forward) on the posed
    mesh: what a depth camera sees of it. ``offset`` places the rays in each pixel (0.5:
    the centres), so that hypotheses can be sampled on another grid than the observation."""
    posed = mesh.copy()
    matrix = np.eye(4)
    matrix[:3, :3] = scale * rotation
    matrix[:3, 3] = translation
    posed.apply_transform(matrix)
    w, h = size
    u, v = np.meshgrid(np.arange(w) + offset, np.arange(h) + offset)
    f = 120.0
    directions = np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones_like(u)], -1).reshape(-1, 3)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origins = np.zeros_like(directions)
    hits, rays, _ = posed.ray.intersects_location(origins, directions, multiple_hits=False)
    return hits


def test_the_score_ranks_right_poses_above_wrong_ones():
    """An asymmetric camera body observed at its true pose: poses within 2 deg / 3 mm
    score above poses 15-40 deg or 2-5 cm away (ROC AUC >= 0.95), and the truth above
    every wrong pose. Hypotheses are ray cast half a pixel off the observation's grid, so
    not even the truth reproduces the observed points."""
    mesh = trimesh.load(Path(__file__).parent / "data" / "compact_camera.obj", process=False)
    upright = np.diag([1.0, -1.0, -1.0])
    truth_r = upright @ Rotation.from_euler("y", 35, degrees=True).as_matrix()
    truth_t, scale = np.array([0.01, 0.02, 0.55]), 0.18
    observed = _t(_seen_points(mesh, truth_r, truth_t, scale))
    rng = np.random.default_rng(3)
    scores, right = [], []
    for trial in range(24):
        good = trial % 2 == 0
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        degrees = rng.uniform(0, 2) if good else rng.uniform(15, 40)
        shift = rng.normal(size=3)
        shift *= (rng.uniform(0, 0.003) if good else rng.uniform(0.02, 0.05)) / np.linalg.norm(
            shift
        )
        if not good and trial % 4 == 1:  # half of the wrong poses: only rotated
            shift *= 0
        elif not good:  # the other half: only shifted
            degrees = 0.0
        r = truth_r @ Rotation.from_rotvec(np.radians(degrees) * axis).as_matrix()
        visible = _t(_seen_points(mesh, r, truth_t + shift, scale, offset=0.0))
        scores.append(consistency(visible, observed, scale).score)
        right.append(good)
    truth_score = consistency(
        _t(_seen_points(mesh, truth_r, truth_t, scale, offset=0.0)), observed, scale
    ).score
    assert roc_auc(scores, right) >= 0.95, (scores, right)
    assert truth_score > max(s for s, g in zip(scores, right, strict=True) if not g)
