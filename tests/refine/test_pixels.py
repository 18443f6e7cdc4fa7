"""The observation as images and the per-pixel render-and-compare objective, against
brute-force loops, hand-worked values and finite differences."""

import math

import numpy as np
import pytest
import torch

from catpose.errors import InputError
from catpose.geometry import Intrinsics, backproject
from catpose.refine import (
    PixelObservation,
    observation_in_window,
    pixel_loss,
    pixel_observation,
    points_observation,
    touches_image_border,
)
from catpose.render.base import RenderOutput, Window


def _scene(seed=0, h=40, w=50):
    """Random depth with holes, an instance blob and other geometry."""
    g = torch.Generator().manual_seed(seed)
    depth = 0.5 + torch.rand(h, w, generator=g, dtype=torch.float64)
    depth[torch.rand(h, w, generator=g) < 0.1] = 0.0
    mask = torch.zeros(h, w, dtype=torch.bool)
    mask[12:27, 18:35] = True
    mask[14, 20] = False
    return depth, mask


def test_pixel_observation_keeps_the_mask_box_and_margin():
    depth, mask = _scene()
    obs = pixel_observation(depth, mask, margin=5)
    assert (obs.x0, obs.y0) == (13, 7)
    assert obs.depth.shape == (26 - 7 + 6, 34 - 13 + 6)
    np.testing.assert_array_equal(obs.depth.numpy(), depth[7:32, 13:40].numpy())
    assert int(obs.mask.sum()) == int(mask.sum())
    clipped = pixel_observation(depth, mask, margin=100)  # clipped at the image border
    assert (clipped.x0, clipped.y0) == (0, 0) and clipped.depth.shape == depth.shape


@pytest.mark.parametrize(
    "depth, mask, margin, match",
    [
        (torch.ones(4, 4), torch.zeros(4, 4, dtype=torch.bool), 2, "empty"),
        (torch.ones(4, 4), torch.ones(4, 5, dtype=torch.bool), 2, "one shape"),
        (torch.ones(4, 4), torch.ones(4, 4, dtype=torch.bool), -1, "margin"),
    ],
)
def test_pixel_observation_refuses_bad_input(depth, mask, margin, match):
    with pytest.raises(InputError, match=match):
        pixel_observation(depth, mask, margin)


def test_points_observation_rebuilds_the_images_of_a_full_backprojection():
    """Back-projecting every valid pixel of the mask and projecting the points again marks
    exactly those pixels, with their depths."""
    depth, mask = _scene(1)
    camera = Intrinsics(60.0, 55.0, 24.3, 19.8, 50, 40)
    points = backproject(depth, camera, mask)
    obs = points_observation(points, camera)
    valid = mask & (depth > 0)
    rows, cols = torch.nonzero(valid, as_tuple=True)
    assert (obs.x0, obs.y0) == (int(cols.min()), int(rows.min()))
    full = torch.zeros_like(depth)
    full[obs.y0 : obs.y0 + obs.depth.shape[0], obs.x0 : obs.x0 + obs.depth.shape[1]] = obs.depth
    np.testing.assert_allclose(full.numpy(), torch.where(valid, depth, 0.0).numpy(), atol=1e-12)
    with pytest.raises(InputError, match="in front"):
        points_observation(points * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64), camera)


@pytest.mark.parametrize("factor", [1, 2, 4])
def test_pooling_onto_a_window_matches_a_brute_force_loop(factor):
    depth, mask = _scene(2, h=64, w=80)
    obs = pixel_observation(depth, mask, margin=6)
    window = Window(-1 + 8 // factor, 2 // factor + 1, 48 // factor, 36 // factor)
    pooled = observation_in_window(obs, window, factor)
    for y in range(window.height):
        for x in range(window.width):
            inst, depths, others, known, n = 0, [], [], 0, factor * factor
            for j in range(factor):
                for i in range(factor):
                    u, v = factor * (window.x0 + x) + i, factor * (window.y0 + y) + j
                    r, c = v - obs.y0, u - obs.x0
                    if not (0 <= r < obs.depth.shape[0] and 0 <= c < obs.depth.shape[1]):
                        continue
                    z, m = float(obs.depth[r, c]), bool(obs.mask[r, c])
                    inst += m
                    known += m or z > 0
                    if m and z > 0:
                        depths.append(z)
                    if not m and z > 0:
                        others.append(z)
            assert float(pooled.instance[y, x]) == pytest.approx(inst / n)
            assert float(pooled.known[y, x]) == pytest.approx(known / n)
            assert float(pooled.depth[y, x]) == pytest.approx(np.mean(depths) if depths else 0.0)
            assert float(pooled.front[y, x]) == pytest.approx(min(others) if others else 0.0)


def _render(coverage, depth):
    return RenderOutput(depth, coverage, coverage, coverage * depth, Window(0, 0, 3, 2))


def test_pixel_loss_by_hand_with_an_occluder():
    """Three-by-two images worked by hand: one pixel of the render lies behind an observed
    occluder (skipped), one is covered but observed as background (penalised), one pixel
    is unknown (skipped)."""
    from catpose.refine import WindowObservation

    coverage = torch.tensor([[1.0, 1.0, 0.5], [1.0, 0.0, 1.0]], dtype=torch.float64)
    depth = torch.tensor([[1.00, 1.00, 1.00], [1.00, 0.00, 1.00]], dtype=torch.float64)
    obs = WindowObservation(
        instance=torch.tensor([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64),
        depth=torch.tensor([[1.01, 0.97, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64),
        front=torch.tensor([[0.0, 0.0, 0.9], [1.5, 0.0, 0.0]], dtype=torch.float64),
        known=torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]], dtype=torch.float64),
    )
    out = pixel_loss(_render(coverage, depth), obs, depth_scale=0.01, occlusion_margin=0.02)
    # silhouette: (0,2) occluded (0.9 < 1.0 - 0.02), (1,2) unknown; (1,0) covered but the
    # background is behind (1.5): error 1; (1,1) observed, not rendered: error 1.
    assert out.occluded == 1
    assert float(out.silhouette) == pytest.approx((0 + 0 + 1 + 1) / 3)
    # depth: residuals 1 cm and 3 cm over the two observed pixels with depth
    assert float(out.depth) == pytest.approx((math.log1p(1.0) + math.log1p(9.0)) / 2)
    assert float(out.loss) == pytest.approx(float(out.silhouette + out.depth))


def test_pixel_loss_gradient_matches_finite_differences():
    """float64 gradcheck in the rendered coverage and weighted depth (the renderer's
    differentiable outputs); the occluder test sees only detached values."""
    from catpose.refine import WindowObservation

    g = torch.Generator().manual_seed(3)
    shape = (6, 7)
    obs = WindowObservation(
        instance=(torch.rand(shape, generator=g, dtype=torch.float64) > 0.4).double(),
        depth=torch.where(torch.rand(shape, generator=g) > 0.3, 1.0 + 0.05 * torch.rand(shape, generator=g, dtype=torch.float64), 0.0),
        front=torch.where(torch.rand(shape, generator=g) > 0.6, 0.8 + 0.5 * torch.rand(shape, generator=g, dtype=torch.float64), 0.0),
        known=(torch.rand(shape, generator=g, dtype=torch.float64) > 0.2).double(),
    )  # fmt: skip
    coverage = (0.1 + 0.8 * torch.rand(shape, generator=g, dtype=torch.float64)).requires_grad_()
    weighted = (coverage.detach() * (1.0 + 0.05 * torch.rand(shape, generator=g, dtype=torch.float64))).requires_grad_()  # fmt: skip

    def loss(c, wd):
        return pixel_loss(RenderOutput(wd / c, c, c, wd, Window(0, 0, 7, 6)), obs).loss

    assert torch.autograd.gradcheck(loss, (coverage, weighted), eps=1e-7, atol=1e-6)


def test_pooling_refuses_a_bad_factor():
    obs = PixelObservation(
        torch.ones(2, 2, dtype=torch.float64), torch.ones(2, 2, dtype=torch.bool), 0, 0
    )
    with pytest.raises(InputError, match="factor"):
        observation_in_window(obs, Window(0, 0, 2, 2), 0)


@pytest.mark.parametrize(
    "rows, cols, touches",
    [
        (slice(10, 20), slice(10, 20), False),  # inside
        (slice(0, 5), slice(10, 20), True),  # top row
        (slice(10, 20), slice(0, 3), True),  # left column
        (slice(35, 40), slice(10, 20), True),  # bottom row (image height 40)
        (slice(10, 20), slice(44, 50), True),  # right column (image width 50)
        (slice(1, 39), slice(1, 49), False),  # one pixel short of every edge
    ],
)
def test_touches_image_border_by_hand(rows, cols, touches):
    """Hand-made masks in a 50x40 image: the mask reaches an edge or it does not, whatever
    margin :func:`pixel_observation` kept (its crop is clipped at the image either way),
    and the same from the instance's back-projected points alone."""
    camera = Intrinsics(60.0, 60.0, 25.0, 20.0, 50, 40)
    depth = torch.full((40, 50), 0.8, dtype=torch.float64)
    mask = torch.zeros(40, 50, dtype=torch.bool)
    mask[rows, cols] = True
    for margin in (0, 3, 100):
        assert touches_image_border(pixel_observation(depth, mask, margin), camera) is touches
    observed = backproject(depth, camera, mask)
    assert touches_image_border(points_observation(observed, camera), camera) is touches
