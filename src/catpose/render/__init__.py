"""Renderers: Mitsuba ray casting (reference), the differentiable Mitsuba depth renderer,
soft rasterizers, and lifting rendered depth back to points."""

from catpose.render.base import (
    DepthRenderer,
    RenderOutput,
    Window,
    canonical_transform,
    window_around,
)
from catpose.render.lift import LiftedPoints, lift, lift_weighted
from catpose.render.mitsuba import MitsubaDepthRenderer
from catpose.render.points import PointRenderer
from catpose.render.raycast import RaycastResult, pixel_ray_directions, raycast_depth
from catpose.render.softras import SoftRasterizer

__all__ = [
    "DepthRenderer",
    "RenderOutput",
    "Window",
    "window_around",
    "canonical_transform",
    "MitsubaDepthRenderer",
    "SoftRasterizer",
    "PointRenderer",
    "LiftedPoints",
    "lift",
    "lift_weighted",
    "RaycastResult",
    "raycast_depth",
    "pixel_ray_directions",
]
