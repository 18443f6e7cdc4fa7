"""The observation as images, for the per-pixel render-and-compare objective.

Render-and-compare (:func:`catpose.refine.render_and_compare` with ``pixels``) compares
the rendered depth and coverage of the posed mesh with the observed depth and instance
mask *pixel by pixel* in the render crop, and must know which pixels of the crop show
something else in front of the object (an occluder: its silhouette there is not
penalised). :class:`PixelObservation` keeps the full-resolution depth and instance mask
around one instance; :func:`observation_in_window` pools them onto the crop renderer's
(possibly downscaled) window.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from catpose.errors import InputError
from catpose.geometry import Intrinsics
from catpose.render.base import Window

__all__ = [
    "PixelObservation",
    "WindowObservation",
    "pixel_observation",
    "points_observation",
    "observation_in_window",
    "touches_image_border",
]


class PixelObservation(NamedTuple):
    """Full-resolution images around one instance.

    Attributes:
        depth: ``(H, W)`` scene z-depth in metres (0 = no data), float64.
        mask: ``(H, W)`` bool, the instance's pixels.
        x0, y0: Full-image pixel of ``depth[0, 0]``.
    """

    depth: torch.Tensor
    mask: torch.Tensor
    x0: int
    y0: int


class WindowObservation(NamedTuple):
    """The observation pooled onto a render window (``(h, w)`` each).

    Attributes:
        instance: Fraction of the pixel's full-resolution block in the instance mask.
        depth: Mean observed depth of the block's instance pixels with data (0: none).
        front: Nearest depth of the block's *other* pixels with data (0: none): an
            occluder where it is in front of the render.
        known: Fraction of the block's pixels that have depth or are in the mask (pixels
            with neither say nothing about the silhouette).
    """

    instance: torch.Tensor
    depth: torch.Tensor
    front: torch.Tensor
    known: torch.Tensor


def pixel_observation(
    depth: torch.Tensor, mask: torch.Tensor, margin: int = 48
) -> PixelObservation:
    """The part of the images within ``margin`` pixels of the instance mask's bounding box.

    Args:
        depth: ``(H, W)`` z-depth in metres, 0 where empty.
        mask: ``(H, W)`` boolean instance mask (at least one pixel).
        margin: Border kept around the mask's bounding box, pixels (>= 0).

    Raises:
        InputError: shapes differ or are not 2-D, an empty mask, a negative margin.
    """
    if depth.dim() != 2 or tuple(mask.shape) != tuple(depth.shape):
        raise InputError(
            f"depth and mask must be (H, W) images of one shape, got {tuple(depth.shape)} "
            f"and {tuple(mask.shape)}"
        )
    if margin < 0:
        raise InputError(f"margin must be >= 0, got {margin}")
    mask = mask.bool()
    rows, cols = torch.nonzero(mask.any(1)), torch.nonzero(mask.any(0))
    if rows.numel() == 0:
        raise InputError("the instance mask is empty")
    h, w = depth.shape
    y0, y1 = max(int(rows.min()) - margin, 0), min(int(rows.max()) + margin + 1, h)
    x0, x1 = max(int(cols.min()) - margin, 0), min(int(cols.max()) + margin + 1, w)
    return PixelObservation(
        depth[y0:y1, x0:x1].double().clone(), mask[y0:y1, x0:x1].clone(), x0, y0
    )


def points_observation(observed: torch.Tensor, intrinsics: Intrinsics) -> PixelObservation:
    """The instance's images rebuilt from its back-projected points (each point marks its
    pixel). Exact for the instance when ``observed`` holds every valid pixel of the mask
    (:func:`catpose.geometry.backproject`). Nothing else is known: the other pixels have
    neither depth nor mask, so :func:`catpose.refine.pixel_loss` skips them and its
    silhouette term only asks the render to cover the observed pixels, not to stay
    inside them (a subsample's holes are skipped alike). Give
    :func:`pixel_observation` of the images where they exist.

    Args:
        observed: ``(N, 3)`` camera-frame points, ``N >= 1``, in front of the camera.
        intrinsics: The camera they were back-projected with.
    """
    if observed.dim() != 2 or observed.shape[-1] != 3 or observed.shape[0] == 0:
        raise InputError(f"observed must be a non-empty (N, 3) tensor, got {tuple(observed.shape)}")
    points = observed.detach().double()
    z = points[:, 2]
    if not bool((z > 1e-9).all()):
        raise InputError("observed points must lie in front of the camera (z > 0)")
    u = torch.round(intrinsics.fx * points[:, 0] / z + intrinsics.cx).long()
    v = torch.round(intrinsics.fy * points[:, 1] / z + intrinsics.cy).long()
    x0, y0 = int(u.min()), int(v.min())
    h, w = int(v.max()) - y0 + 1, int(u.max()) - x0 + 1
    depth = torch.zeros(h, w, dtype=torch.float64)
    mask = torch.zeros(h, w, dtype=torch.bool)
    depth[v - y0, u - x0] = z
    mask[v - y0, u - x0] = True
    return PixelObservation(depth, mask, x0, y0)


def observation_in_window(
    observation: PixelObservation, window: Window, factor: int
) -> WindowObservation:
    """Pool the full-resolution observation onto a render window.

    A window of a camera downscaled by ``1 / factor`` (:func:`catpose.render.crops.
    scaled_intrinsics`) has pixel ``(x, y)`` exactly over the full-resolution block
    ``[factor x, factor x + factor) x [factor y, factor y + factor)``.

    Args:
        observation: The full-resolution images.
        window: The render window, in the downscaled camera's pixels.
        factor: Integer downscale (1, 2, 4, ...).

    Returns:
        :class:`WindowObservation` of ``(window.height, window.width)`` float64 images.
    """
    if factor < 1:
        raise InputError(f"factor must be a positive integer, got {factor}")
    k = int(factor)
    full = Window(
        window.x0 * k - observation.x0, window.y0 * k - observation.y0,
        window.width * k, window.height * k,
    )  # fmt: skip
    depth = full.crop(observation.depth)
    mask = full.crop(observation.mask.double())
    inside = full.crop(torch.ones_like(observation.depth))  # 0 outside the stored images
    has_depth = (depth > 0).double()
    other = (1 - mask) * has_depth

    def blocks(image: torch.Tensor) -> torch.Tensor:  # (h k, w k) -> (h, w, k k)
        return image.reshape(window.height, k, window.width, k).permute(0, 2, 1, 3).flatten(2)

    depths = blocks(depth)
    instance = blocks(mask).mean(-1)
    weight = blocks(mask * has_depth)
    mean_depth = (depths * weight).sum(-1) / weight.sum(-1).clamp_min(1)
    front = torch.where(blocks(other) > 0, depths, torch.inf).amin(-1)
    front = torch.where(torch.isinf(front), 0.0, front)
    known = blocks(inside * torch.clamp(mask + has_depth, max=1)).mean(-1)
    return WindowObservation(instance, mean_depth, front, known)


def touches_image_border(observation: PixelObservation, intrinsics: Intrinsics) -> bool:
    """Whether the instance mask reaches an edge of the image: the object may go on
    beyond it, and what lies there is not observed.

    Args:
        observation: The instance's images (:func:`pixel_observation` or
            :func:`points_observation`), cropped from an image of ``intrinsics``' size.
        intrinsics: The camera (its ``width`` and ``height`` are the image's).
    """
    mask = observation.mask
    h, w = mask.shape
    x0, y0 = observation.x0, observation.y0
    return bool(
        (x0 <= 0 and mask[:, 0].any())
        or (y0 <= 0 and mask[0].any())
        or (x0 + w >= intrinsics.width and mask[:, -1].any())
        or (y0 + h >= intrinsics.height and mask[-1].any())
    )
