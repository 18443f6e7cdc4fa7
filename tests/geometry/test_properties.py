"""Property-based tests (hypothesis) of the geometry core.

Oracles: a similarity drawn by the test and applied with numpy (Umeyama must recover
it), scipy's rotations, and the pinhole formulas written out here (round trips).
"""

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry import (
    Intrinsics,
    axis_angle_to_matrix,
    backproject,
    geodesic_angle,
    matrix_to_axis_angle,
    matrix_to_quaternion,
    project,
    quaternion_to_matrix,
    umeyama,
)

FAST = settings(max_examples=40, deadline=None)
finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)
quaternions = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 0.1)


def _well_spread(points: np.ndarray) -> bool:
    centred = points - points.mean(0)
    return np.linalg.svd(centred, compute_uv=False)[2] > 0.05 * np.sqrt(len(points))


@FAST
@given(
    q=quaternions,
    scale=st.floats(0.05, 20.0),
    t=arrays(np.float64, 3, elements=st.floats(-5, 5)),
    src=arrays(np.float64, (12, 3), elements=finite),
)
def test_umeyama_recovers_any_similarity_from_exact_correspondences(q, scale, t, src):
    assume(_well_spread(src))
    rotation = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()  # scipy: scalar last
    dst = scale * src @ rotation.T + t
    fit = umeyama(torch.from_numpy(src), torch.from_numpy(dst))
    assert float(fit.scale) == pytest.approx(scale, rel=1e-8)
    np.testing.assert_allclose(fit.rotation.numpy(), rotation, atol=1e-8)
    np.testing.assert_allclose(fit.translation.numpy(), t, atol=1e-7 * (1 + scale))


@FAST
@given(
    q=quaternions,
    src=arrays(np.float64, (10, 3), elements=finite),
    weights=arrays(np.float64, 10, elements=st.floats(0.1, 10.0)),
)
def test_umeyama_is_a_proper_rotation_and_beats_the_truth_on_noisy_data(q, src, weights):
    assume(_well_spread(src))
    rotation = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    noise = np.random.default_rng(int(abs(q[0]) * 1e6)).normal(0, 0.05, src.shape)
    dst = 2.0 * src @ rotation.T + 0.3 + noise
    fit = umeyama(torch.from_numpy(src), torch.from_numpy(dst), torch.from_numpy(weights))
    r = fit.rotation.numpy()
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-10)

    def cost(s, rot, t):
        return float((weights * ((dst - (s * src @ rot.T + t)) ** 2).sum(1)).sum())

    best = cost(float(fit.scale), r, fit.translation.numpy())
    assert best <= cost(2.0, rotation, np.full(3, 0.3)) + 1e-9  # the least-squares optimum


@settings(max_examples=20, deadline=None)
@given(
    point=arrays(np.float64, 3, elements=finite), direction=arrays(np.float64, 3, elements=finite)
)
def test_umeyama_refuses_collinear_points(point, direction):
    assume(np.linalg.norm(direction) > 0.1)
    src = point + np.linspace(-1, 1, 6)[:, None] * direction
    with pytest.raises(DegenerateInputError):
        umeyama(torch.from_numpy(src), torch.from_numpy(src))


@FAST
@given(q=quaternions)
def test_quaternions_match_scipy_and_round_trip(q):
    mine = quaternion_to_matrix(torch.from_numpy(q)).numpy()
    oracle = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(mine, oracle, atol=1e-12)
    back = matrix_to_quaternion(torch.from_numpy(oracle)).numpy()
    unit = q / np.linalg.norm(q)
    unit = unit if unit[0] >= 0 else -unit
    assert back[0] >= 0
    # q and -q are the same rotation; at w = 0 both signs are valid: compare the matrices
    np.testing.assert_allclose(
        Rotation.from_quat(back[[1, 2, 3, 0]]).as_matrix(), oracle, atol=1e-9
    )
    if unit[0] > 1e-6:
        np.testing.assert_allclose(back, unit, atol=1e-9)


@FAST
@given(rotvec=arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)))
def test_axis_angle_matches_scipy_and_round_trips(rotvec):
    assume(0.0 < np.linalg.norm(rotvec) < np.pi - 1e-3)
    matrix = axis_angle_to_matrix(torch.from_numpy(rotvec))
    np.testing.assert_allclose(matrix.numpy(), Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrix_to_axis_angle(matrix).numpy(), rotvec, atol=1e-8)
    angle = geodesic_angle(matrix, torch.eye(3, dtype=torch.float64))
    assert float(angle) == pytest.approx(np.linalg.norm(rotvec), abs=1e-6)


cameras = st.builds(
    Intrinsics,
    fx=st.floats(20.0, 2000.0),
    fy=st.floats(20.0, 2000.0),
    cx=st.floats(-10.0, 70.0),
    cy=st.floats(-10.0, 50.0),
    width=st.integers(1, 64),
    height=st.integers(1, 48),
)


@FAST
@given(camera=cameras, data=st.data())
def test_backproject_then_project_returns_the_pixel_centres(camera, data):
    depth = data.draw(
        arrays(
            np.float64,
            (camera.height, camera.width),
            elements=st.one_of(st.just(0.0), st.floats(0.05, 50.0)),
        )
    )
    points = backproject(torch.from_numpy(depth), camera)
    rows, cols = np.nonzero(depth > 0)  # row-major order, as documented
    assert points.shape == (len(rows), 3)
    np.testing.assert_allclose(points[:, 2].numpy(), depth[rows, cols])
    np.testing.assert_allclose(
        points[:, 0].numpy(), (cols - camera.cx) * depth[rows, cols] / camera.fx
    )
    if len(rows):
        pixels = project(points, camera).numpy()
        np.testing.assert_allclose(pixels, np.stack([cols, rows], 1), atol=1e-9)


@FAST
@given(
    camera=cameras,
    points=arrays(np.float64, (7, 3), elements=st.floats(-3.0, 3.0)),
)
def test_project_then_backproject_along_the_ray_returns_the_point(camera, points):
    points[:, 2] = np.abs(points[:, 2]) + 0.1
    uv = project(torch.from_numpy(points), camera).numpy()
    z = points[:, 2]
    rebuilt = np.stack(
        [(uv[:, 0] - camera.cx) * z / camera.fx, (uv[:, 1] - camera.cy) * z / camera.fy, z], 1
    )
    np.testing.assert_allclose(rebuilt, points, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    bad=st.sampled_from([float("nan"), float("inf"), -float("inf"), -0.5]),
    at=st.tuples(st.integers(0, 3), st.integers(0, 4)),
)
def test_backproject_refuses_non_finite_or_negative_depth(bad, at):
    depth = torch.full((4, 5), 1.0, dtype=torch.float64)
    depth[at] = bad
    with pytest.raises(InputError, match="depth"):
        backproject(depth, Intrinsics(10.0, 10.0, 2.0, 1.5, 5, 4))
    with pytest.raises(InputError, match="behind the camera|NaN"):
        project(
            torch.tensor([[0.0, 0.0, bad if bad != -0.5 else -1.0]]),
            Intrinsics(10.0, 10.0, 2.0, 1.5, 5, 4),
        )
