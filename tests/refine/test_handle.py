"""Reading a mug's handle off the observation: for mugs of the family's held-out shapes
(other handle shapes, reaches and heights than the template's), seen from several sides,
the turn :func:`find_handle` gives brings a pose that is wrong about the up axis to
within 10 deg of the pose the observation was ray cast from (trimesh, the oracle)."""

import math

import pytest
import torch
import trimesh

from catpose.errors import InputError
from catpose.eval.baselines import UPRIGHT
from catpose.geometry import Intrinsics, Similarity, TriangleMesh, geodesic_angle
from catpose.refine import ICP_PASSES, find_handle, refine_with_icp, turned, visible_points
from catpose.render.crops import crop_renderer_for
from catpose.shapes import make_instance, template

F64 = torch.float64
CAMERA = Intrinsics(295.5, 295.1, 160.3, 121.1, 320, 240)
"""The demo's camera: a handle 4 mm thick at 0.55 m is 2 pixels wide (the test module's
smaller camera shows thin handles as a pixel or none)."""


def _pose(yaw: float, elevation: float) -> Similarity:
    """A mug 0.55 m in front of the camera, its handle turned ``yaw`` deg from pointing
    right, seen from ``elevation`` deg above."""
    tilt = torch.tensor(
        trimesh.transformations.rotation_matrix(math.radians(elevation), [1, 0, 0])[:3, :3]
    )
    rotation = tilt @ UPRIGHT @ turned(Similarity.identity((), F64), yaw).rotation
    return Similarity(
        torch.tensor(0.15, dtype=F64), rotation, torch.tensor([0.01, 0.0, 0.55], dtype=F64)
    )


def _degrees(a: Similarity, b: Similarity) -> float:
    return math.degrees(float(geodesic_angle(a.rotation, b.rotation)))


@pytest.fixture(scope="module")
def model() -> TriangleMesh:
    mug = template("mug")
    return TriangleMesh(mug.vertices.double(), mug.faces)


@pytest.fixture(scope="module")
def placed(model):
    """``placed(start, observed)``: ICP of the template's visible points from ``start``,
    as :class:`catpose.pipeline.PoseEstimator` places the body before the handle."""
    crops = crop_renderer_for("mitsuba", CAMERA, spp=1, window=64)

    def run(start, observed):
        pose = start
        for _ in range(ICP_PASSES):
            pose = refine_with_icp(pose, visible_points(crops, pose, model, observed), observed)
        return pose

    return run


_OBSERVATIONS: dict = {}


def _observed(observe, seed: int, yaw: float) -> tuple[Similarity, torch.Tensor]:
    """A held-out mug instance ray cast at ``_pose(yaw, 25)``, plus a clump of 60 stray
    points 9-12 cm from its centre (background pixels the mask bled onto, mixed edge
    pixels) that must not be taken for a handle."""
    if (seed, yaw) not in _OBSERVATIONS:
        truth = _pose(yaw, 25.0)
        points = observe(make_instance("mug", seed, "test").mesh, truth, CAMERA)
        line = torch.linspace(0.09, 0.12, 60, dtype=F64)[:, None]
        strays = truth.translation + line * torch.tensor([-0.98, 0.0, 0.2], dtype=F64)
        _OBSERVATIONS[seed, yaw] = truth, torch.cat([points, strays])
    return _OBSERVATIONS[seed, yaw]


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("yaw", [-60.0, 20.0, 200.0])
@pytest.mark.parametrize("wrong_by", [90.0, 180.0, 250.0])
def test_the_handle_turn_recovers_the_pose_of_a_mug_with_another_handle(
    model, observe, placed, seed, yaw, wrong_by
):
    truth, observed = _observed(observe, seed, yaw)
    start = placed(turned(truth, wrong_by), observed)  # the template placed, wrong side
    assert _degrees(start, truth) > 60.0
    handle = find_handle(start, model, observed)
    assert handle is not None and handle.points >= 6
    aligned = turned(start, handle.turn, handle.centre)
    assert _degrees(aligned, truth) < 10.0


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("too_large", [1.08, 1.15])
def test_the_handle_is_found_from_a_pose_too_large_for_the_body(model, observe, seed, too_large):
    """A pose on the wrong side and ``too_large`` times the true scale (scaled ICP sizes a
    mug's template by its widest observed points and may inflate it so): the body's
    radius is refitted with its axis, so the handle is still told from the body and the
    turn brings the pose within 10 deg of the truth (trimesh ray casting, the oracle)."""
    truth, observed = _observed(observe, seed, 20.0)
    wrong = turned(truth, 180.0)
    start = Similarity(truth.scale * too_large, wrong.rotation, wrong.translation)
    handle = find_handle(start, model, observed)
    assert handle is not None and handle.points >= 6
    assert _degrees(turned(start, handle.turn, handle.centre), truth) < 10.0


def test_a_handle_hidden_behind_the_body_is_not_seen(model, observe):
    # handle pointing away from the camera (+x of the object towards camera +z), seen level
    truth = _pose(90.0, 0.0)
    assert torch.allclose(truth.rotation @ torch.tensor([1.0, 0, 0], dtype=F64),
                          torch.tensor([0.0, 0, 1], dtype=F64), atol=1e-12)  # fmt: skip
    observed = observe(model, truth, CAMERA)
    assert find_handle(truth, model, observed) is None
    # the same mug turned to show its handle is seen
    shown = _pose(0.0, 0.0)
    assert find_handle(shown, model, observe(model, shown, CAMERA)) is not None


def test_bad_observations_are_refused(model):
    pose = _pose(0.0, 0.0)
    with pytest.raises(InputError, match="observed"):
        find_handle(pose, model, torch.zeros(0, 3, dtype=F64))
    with pytest.raises(InputError, match="observed"):
        find_handle(pose, model, torch.zeros(5, 2, dtype=F64))
