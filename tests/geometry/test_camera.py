"""Back-projection and projection: hand-worked pixels and round trips."""

import numpy as np
import pytest
import torch

from catpose.errors import InputError
from catpose.geometry import Intrinsics, backproject, project

ODD = Intrinsics(fx=500.0, fy=400.0, cx=3.25, cy=1.5, width=6, height=4)


def test_presets_hold_the_published_values():
    real = Intrinsics.nocs_real()
    assert (real.fx, real.fy, real.cx, real.cy, real.width, real.height) == (
        591.0125, 590.16775, 322.525, 244.11084, 640, 480)  # fmt: skip
    cam = Intrinsics.nocs_camera()
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (577.5, 577.5, 319.5, 239.5)
    assert Intrinsics.parse("nocs-real") == real
    assert Intrinsics.parse("500,400,3.25,1.5,6,4") == ODD
    with pytest.raises(InputError):
        Intrinsics.parse("500,400")


def test_backproject_hand_worked_pixel_centres():
    depth = torch.zeros(4, 6, dtype=torch.float64)
    depth[2, 5] = 2.0  # row v=2, column u=5
    points = backproject(depth, ODD)
    np.testing.assert_allclose(points.numpy(), [[(5 - 3.25) * 2 / 500, (2 - 1.5) * 2 / 400, 2.0]])


def test_mask_selects_pixels_in_row_major_order():
    depth = torch.full((4, 6), 1.5)
    mask = torch.zeros(4, 6, dtype=torch.bool)
    mask[0, 4] = mask[3, 1] = True
    pts = backproject(depth, ODD, mask)
    np.testing.assert_allclose(project(pts, ODD).numpy(), [[4, 0], [1, 3]], atol=1e-5)


def test_round_trip_with_unequal_focal_lengths():
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(4, 6, generator=gen, dtype=torch.float64) + 0.5
    pts = backproject(depth, ODD)
    uv = project(pts, ODD)
    v, u = np.meshgrid(np.arange(4), np.arange(6), indexing="ij")
    np.testing.assert_allclose(uv.numpy(), np.stack([u.ravel(), v.ravel()], 1), atol=1e-12)
    # and points -> pixels -> points
    cloud = torch.tensor([[0.1, -0.2, 1.3], [-0.4, 0.3, 2.2]], dtype=torch.float64)
    uv = project(cloud, ODD)
    z = cloud[:, 2]
    back = torch.stack(((uv[:, 0] - ODD.cx) * z / ODD.fx, (uv[:, 1] - ODD.cy) * z / ODD.fy, z), 1)
    np.testing.assert_allclose(back.numpy(), cloud.numpy(), atol=1e-12)


def test_backproject_is_differentiable_in_depth():
    depth = torch.full((4, 6), 2.0, dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda d: backproject(d, ODD), (depth,))


@pytest.mark.parametrize(
    "depth, match",
    [
        (torch.zeros(5, 6), "4x6"),
        (torch.zeros(4, 6, dtype=torch.int32), "float32 or float64"),
        (torch.full((4, 6), float("nan")), "NaN"),
        (torch.full((4, 6), -1.0), "negative"),
    ],
)
def test_bad_depth_is_rejected(depth, match):
    with pytest.raises(InputError, match=match):
        backproject(depth, ODD)


def test_project_rejects_points_behind_the_camera():
    with pytest.raises(InputError, match="behind"):
        project(torch.tensor([[0.0, 0.0, -1.0]]), ODD)


def test_bad_intrinsics_are_rejected():
    with pytest.raises(InputError, match="fx"):
        Intrinsics(0.0, 1.0, 0.0, 0.0, 10, 10)
    with pytest.raises(InputError, match="width"):
        Intrinsics(1.0, 1.0, 0.0, 0.0, 0, 10)
