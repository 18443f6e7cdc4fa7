"""The supporting plane as the up axis: the plane of a constructed depth image, the
upright turn (hand-worked), and ICP that turns only about the plane's normal recovering a
tilted start where free ICP does not (the oracle: the pose a trimesh ray cast was made
from)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from catpose import backend
from catpose.errors import InputError
from catpose.eval.baselines import UPRIGHT
from catpose.geometry import Similarity, TriangleMesh, geodesic_angle
from catpose.refine import (
    ICP_PASSES,
    refine_with_icp,
    support_plane,
    turned,
    upright,
    visible_points,
)
from catpose.render.crops import crop_renderer_for
from catpose.shapes import template


def _rotation(degrees, axis):
    return torch.tensor(
        trimesh.transformations.rotation_matrix(math.radians(degrees), axis)[:3, :3]
    )


def _degrees(a, b):
    return math.degrees(float(geodesic_angle(a, b)))


def _table_depth(camera, normal, offset):
    """z-depth of the plane ``normal . x + offset = 0`` seen by ``camera`` (ray casting by
    hand: ``t = -offset / (normal . d)`` along the pixel-centre ray ``d``)."""
    u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    rays = np.stack(
        [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones(u.shape)], -1
    )
    t = -offset / (rays @ normal)
    return torch.tensor(np.where(t > 0, t, 0.0))


def test_the_table_is_found_outside_the_objects_and_faces_the_camera(camera):
    normal = (
        _rotation(40, [1, 0, 0]) @ torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    ).numpy()
    depth = _table_depth(camera, normal, 0.45)
    objects = torch.zeros(depth.shape, dtype=torch.bool)
    objects[30:60, 40:80] = True  # an object in front of the table, masked out
    depth[objects] = 0.35
    clutter = torch.zeros_like(objects)
    clutter[75:92, 90:120] = True  # something unmasked, off the plane
    depth[clutter] = depth[clutter] - 0.05
    plane = support_plane(depth, objects, camera)
    assert plane is not None
    assert float(plane.normal @ torch.tensor(normal)) > math.cos(math.radians(0.1))
    assert plane.offset == pytest.approx(0.45, abs=1e-6)  # the camera is on the normal's side
    # flipping the sign of the construction's normal finds the same oriented plane
    again = support_plane(_table_depth(camera, -normal, -0.45), objects, camera)
    assert torch.allclose(again.normal, plane.normal, atol=1e-9)


def test_no_plane_when_the_background_is_scattered_or_empty(camera):
    rng = np.random.default_rng(0)
    scattered = torch.tensor(rng.uniform(0.3, 2.0, (camera.height, camera.width)))
    nothing = torch.zeros(scattered.shape, dtype=torch.bool)
    assert support_plane(scattered, nothing, camera) is None
    assert support_plane(torch.zeros_like(scattered), nothing, camera) is None
    with pytest.raises(InputError, match="shape"):
        support_plane(scattered, nothing[:-1], camera)


@pytest.mark.parametrize("tilt", [5.0, 35.0, 120.0, 180.0])
def test_upright_is_the_smallest_turn_about_the_centre(tilt):
    up = torch.tensor([0.0, -0.6, -0.8], dtype=torch.float64)
    standing = Similarity(
        torch.tensor(0.2, dtype=torch.float64),
        torch.tensor([[1.0, 0.0, 0.0], [0.0, -0.6, 0.8], [0.0, -0.8, -0.6]], dtype=torch.float64),
        torch.tensor([0.1, 0.0, 0.6], dtype=torch.float64),
    )
    assert torch.allclose(standing.rotation[:, 1], up)
    tilted = Similarity(standing.scale, _rotation(tilt, [1.0, 0.0, 0.0]) @ standing.rotation,
                        standing.translation)  # fmt: skip
    fixed = upright(tilted, up)
    assert torch.allclose(fixed.rotation[:, 1], up, atol=1e-12)
    assert torch.equal(fixed.translation, tilted.translation) and fixed.scale == tilted.scale
    # the turn is no larger than the tilt, and about an axis normal to up
    assert _degrees(fixed.rotation, tilted.rotation) == pytest.approx(tilt, abs=1e-6)
    if tilt < 180.0:  # a tilt about the camera x: undone exactly
        assert torch.allclose(fixed.rotation, standing.rotation, atol=1e-9)
    assert torch.linalg.det(fixed.rotation) == pytest.approx(1.0)
    with pytest.raises(InputError):
        upright(tilted, torch.zeros(3, dtype=torch.float64))


@pytest.fixture(scope="module")
def camera_case(camera, observe):
    backend.init()
    body = template("camera")
    mesh = TriangleMesh(body.vertices.double(), body.faces)
    view = _rotation(30, [1, 0, 0])  # seen from 30 deg above
    truth = Similarity(torch.tensor(0.16, dtype=torch.float64),
                       view @ UPRIGHT @ turned(Similarity.identity((), torch.float64), 20.0).rotation,
                       torch.tensor([0.0, 0.01, 0.6], dtype=torch.float64))  # fmt: skip
    observed = observe(mesh, truth)
    crops = crop_renderer_for("mitsuba", camera, spp=1, window=64)

    def icp_from(start, axis=None):
        pose, seen = start, visible_points(crops, start, mesh, observed)
        for _ in range(ICP_PASSES):
            pose = refine_with_icp(pose, seen, observed, axis=axis)
            seen = visible_points(crops, pose, mesh, observed)
        return pose

    return truth, icp_from


@pytest.mark.parametrize("yaw,tilt", [(12.0, 25.0), (-15.0, 40.0), (8.0, -30.0)])
def test_icp_about_the_table_normal_recovers_a_tilted_start(camera_case, yaw, tilt):
    truth, icp_from = camera_case
    up = truth.rotation[:, 1]
    start = turned(truth, yaw)
    start = Similarity(start.scale * 1.05, start.rotation @ _rotation(tilt, [0, 0, 1]),
                       start.translation + torch.tensor([0.01, -0.005, 0.01], dtype=torch.float64))  # fmt: skip
    constrained = icp_from(upright(start, up), axis=up)
    assert torch.allclose(constrained.rotation[:, 1], up, atol=1e-9)  # it stays upright
    assert _degrees(constrained.rotation, truth.rotation) < 3.0
    assert float((constrained.translation - truth.translation).norm()) < 0.005
    free = icp_from(start)
    assert _degrees(free.rotation, truth.rotation) > _degrees(constrained.rotation, truth.rotation)


def test_an_upright_laptop_turned_half_round_is_told_apart_by_the_score(camera, observe):
    """Upright, the half turn puts the lid over the base's other side: selection among
    the start and its UPRIGHT_TURNS finds the side the laptop was ray cast from."""
    from catpose.refine import UPRIGHT_TURNS, select_hypothesis

    backend.init()
    laptop = template("laptop")
    mesh = TriangleMesh(laptop.vertices.double(), laptop.faces)
    truth = Similarity(torch.tensor(0.3, dtype=torch.float64),
                       _rotation(35, [1, 0, 0]) @ UPRIGHT @ _rotation(25, [0, 1, 0]),
                       torch.tensor([0.0, 0.02, 0.75], dtype=torch.float64))  # fmt: skip
    observed = observe(mesh, truth)
    crops = crop_renderer_for("mitsuba", camera, spp=1, window=64)
    up = truth.rotation[:, 1]

    def icp_from(start):
        pose, seen = start, visible_points(crops, start, mesh, observed)
        for _ in range(ICP_PASSES):
            pose = refine_with_icp(pose, seen, observed, axis=up)
            seen = visible_points(crops, pose, mesh, observed)
        return pose, seen

    wrong = turned(truth, 180.0 + 10.0)
    alone, _ = icp_from(wrong)
    assert _degrees(alone.rotation, truth.rotation) > 90.0  # ICP keeps the wrong side
    chosen = select_hypothesis(wrong, observed, icp_from, UPRIGHT_TURNS["laptop"])
    assert chosen.turn == 180.0
    assert _degrees(chosen.similarity.rotation, truth.rotation) < 3.0


def test_estimate_points_refuses_an_up_that_is_not_a_3_vector():
    from catpose.pipeline import PoseEstimator

    estimator = PoseEstimator.__new__(PoseEstimator)  # the check runs before any network
    estimator.refine, estimator.config = "icp", None
    observed = torch.rand(200, 3, dtype=torch.float64)
    with pytest.raises(InputError, match=r"up must be a \(3,\) tensor"):
        estimator.estimate_points(observed, None, "mug", up=torch.ones(2))
