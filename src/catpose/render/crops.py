"""Rendering only an object's crop, at a resolution that fits a fixed-size window.

Training and test-time refinement render one object at a time. A fixed window size
keeps one compiled Mitsuba kernel for every call; objects whose projection is larger
than the window are rendered with the camera downscaled by a power of two (pixel
centres kept, see :func:`scaled_intrinsics`), so the lifted points are still
camera-frame metres and compare directly with the full-resolution observation.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from catpose.errors import ConfigError
from catpose.geometry import Intrinsics
from catpose.render.base import DepthRenderer, Window, window_around

__all__ = [
    "RENDERERS",
    "make_renderer",
    "scaled_intrinsics",
    "ObjectCropRenderer",
    "crop_renderer_for",
]

RENDERERS = ("mitsuba", "mitsuba-interior", "mitsuba-projective", "softras", "points")
"""Renderer names: silhouette-correct Mitsuba (edge sampling), Mitsuba with interior
gradients only, Mitsuba's projective-sampling estimator, the soft rasterizer, and the
point splat renderer (for point templates, Ours-P)."""


def make_renderer(name: str, intrinsics: Intrinsics, spp: int = 1, **options) -> DepthRenderer:
    """A renderer by name (:data:`RENDERERS`) for ``intrinsics``.

    Raises:
        ConfigError: unknown name.
    """
    if name == "points":
        from catpose.render.points import PointRenderer

        return PointRenderer(intrinsics, **options)
    if name == "softras":
        from catpose.render.softras import SoftRasterizer

        return SoftRasterizer(intrinsics, **options)
    if name in ("mitsuba", "mitsuba-interior", "mitsuba-projective"):
        from catpose.render.mitsuba import MitsubaDepthRenderer

        return MitsubaDepthRenderer(
            intrinsics,
            spp=spp,
            boundary=name != "mitsuba-interior",
            estimator="projective" if name == "mitsuba-projective" else "edge",
            **options,
        )
    raise ConfigError(f"unknown renderer {name!r}; choose one of {', '.join(RENDERERS)}")


def scaled_intrinsics(intrinsics: Intrinsics, factor: float) -> Intrinsics:
    """The camera resampled by ``factor`` (0.5: half resolution).

    Pixel ``u`` is centred at continuous coordinate ``u``, so the new principal point
    is ``factor * (c + 0.5) - 0.5``.
    """
    if factor == 1:
        return intrinsics
    return Intrinsics(
        intrinsics.fx * factor,
        intrinsics.fy * factor,
        factor * (intrinsics.cx + 0.5) - 0.5,
        factor * (intrinsics.cy + 0.5) - 0.5,
        max(int(round(intrinsics.width * factor)), 1),
        max(int(round(intrinsics.height * factor)), 1),
    )


class ObjectCropRenderer:
    """Renders an object inside a ``window x window`` crop around its observation.

    Args:
        intrinsics: The full-resolution camera.
        factory: Builds a renderer for a (scaled) camera, e.g.
            ``lambda k: make_renderer("mitsuba", k)``.
        window: Crop side in pixels.
        margin: Border kept around the observation's projected extent (fraction).
        levels: Downscale factors tried, largest first.
    """

    def __init__(
        self,
        intrinsics: Intrinsics,
        factory: Callable[[Intrinsics], DepthRenderer],
        window: int = 64,
        margin: float = 0.2,
        levels: tuple[float, ...] = (1.0, 0.5, 0.25, 0.125),
    ):
        if window < 8:
            raise ConfigError(f"render window must be at least 8 pixels, got {window}")
        self.intrinsics, self.factory = intrinsics, factory
        self.window, self.margin, self.levels = int(window), float(margin), tuple(levels)
        self._renderers: dict[float, DepthRenderer] = {}

    def level(self, observed_points: torch.Tensor) -> float:
        """The largest downscale factor whose crop holds the observation's projection."""
        with torch.no_grad():
            p = observed_points[observed_points[:, 2] > 1e-6].double()
            if p.shape[0] == 0:
                return self.levels[-1]
            u = self.intrinsics.fx * p[:, 0] / p[:, 2]
            v = self.intrinsics.fy * p[:, 1] / p[:, 2]
            extent = max(float(u.max() - u.min()), float(v.max() - v.min()), 1.0)
        need = extent * (1 + 2 * self.margin)
        for factor in self.levels:
            if need * factor <= self.window:
                return factor
        return self.levels[-1]

    def prepare(self, observed_points: torch.Tensor) -> tuple[DepthRenderer, Intrinsics, Window]:
        """The renderer, its camera and the crop for an object observed at ``(N, 3)``."""
        factor = self.level(observed_points)
        camera = scaled_intrinsics(self.intrinsics, factor)
        if factor not in self._renderers:
            self._renderers[factor] = self.factory(camera)
        window = window_around(observed_points, camera, size=(self.window, self.window))
        return self._renderers[factor], camera, window


def crop_renderer_for(
    name: str, intrinsics: Intrinsics, spp: int = 1, window: int = 64, margin: float = 0.2
) -> ObjectCropRenderer:
    """An :class:`ObjectCropRenderer` of renderer ``name`` (``spp`` applies to Mitsuba)."""
    mitsuba = name.startswith("mitsuba")
    return ObjectCropRenderer(
        intrinsics,
        lambda k: make_renderer(name, k, spp=spp) if mitsuba else make_renderer(name, k),
        window=window,
        margin=margin,
    )
