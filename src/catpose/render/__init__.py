"""Renderers: Mitsuba ray casting (reference depth); differentiable renderers follow."""

from catpose.render.raycast import RaycastResult, pixel_ray_directions, raycast_depth

__all__ = ["RaycastResult", "raycast_depth", "pixel_ray_directions"]
