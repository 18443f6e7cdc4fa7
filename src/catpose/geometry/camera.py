"""Pinhole intrinsics, back-projection and projection (OpenCV / NOCS conventions).

Camera frame: x right, y down, z forward (OpenCV). The pixel in column ``u``, row
``v`` (integer indices) is centred at the continuous image coordinate ``(u, v)``:
it back-projects to ``((u - cx) z / fx, (v - cy) z / fy, z)`` and :func:`project`
returns those continuous coordinates. Depth is camera-space z in metres, 0 where
there is no measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor

__all__ = ["Intrinsics", "backproject", "project", "pixel_grid"]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics and image size.

    Attributes:
        fx, fy: Focal lengths in pixels (may differ).
        cx, cy: Principal point in pixels (pixel-centre convention, see module doc).
        width, height: Image size in pixels.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise InputError(f"intrinsics {name} must be a finite number, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics fx and fy must be positive, got {self.fx}, {self.fy}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise InputError(f"intrinsics {name} must be a positive integer, got {value!r}")

    @classmethod
    def nocs_real(cls) -> Intrinsics:
        """The NOCS-REAL275 camera (640x480)."""
        return cls(591.0125, 590.16775, 322.525, 244.11084, 640, 480)

    @classmethod
    def nocs_camera(cls) -> Intrinsics:
        """The NOCS-CAMERA25 synthetic camera (640x480)."""
        return cls(577.5, 577.5, 319.5, 239.5, 640, 480)

    @classmethod
    def from_matrix(cls, k: torch.Tensor | list, width: int, height: int) -> Intrinsics:
        """From a 3x3 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        k = torch.as_tensor(k, dtype=torch.float64)
        if k.shape != (3, 3):
            raise InputError(f"camera matrix must be 3x3, got shape {tuple(k.shape)}")
        if abs(float(k[0, 1])) > 1e-9:
            raise InputError("camera matrix has a skew term; catpose supports zero skew only")
        return cls(
            float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(width), int(height)
        )

    @classmethod
    def parse(cls, text: str) -> Intrinsics:
        """From ``"nocs-real"``, ``"nocs-camera"`` or ``"fx,fy,cx,cy[,width,height]"``.

        The image size defaults to 640x480 when not given.
        """
        presets = {"nocs-real": cls.nocs_real, "nocs-camera": cls.nocs_camera}
        key = text.strip().lower()
        if key in presets:
            return presets[key]()
        parts = [p for p in key.split(",") if p.strip()]
        if len(parts) not in (4, 6):
            raise InputError(
                f"intrinsics {text!r}: expected nocs-real, nocs-camera or "
                f"fx,fy,cx,cy[,width,height]"
            )
        try:
            fx, fy, cx, cy = (float(p) for p in parts[:4])
            width, height = (int(p) for p in parts[4:]) if len(parts) == 6 else (640, 480)
        except ValueError:
            raise InputError(f"intrinsics {text!r}: values must be numbers") from None
        return cls(fx, fy, cx, cy, width, height)

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The 3x3 camera matrix K."""
        return torch.tensor(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=dtype
        )

    def crop(self, x0: int, y0: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the window with top-left pixel ``(x0, y0)`` of this image."""
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, int(width), int(height))

    def check_image(self, image: torch.Tensor, name: str = "depth") -> None:
        """Raise :class:`InputError` unless ``image`` is ``(height, width)``."""
        if tuple(image.shape[-2:]) != (self.height, self.width) or image.dim() < 2:
            raise InputError(
                f"{name} has shape {tuple(image.shape)} but the intrinsics describe a "
                f"{self.height}x{self.width} (HxW) image"
            )


def pixel_grid(
    intrinsics: Intrinsics, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """Continuous coordinates ``(u, v)`` of every pixel centre, each ``(H, W)``."""
    v, u = torch.meshgrid(
        torch.arange(intrinsics.height, dtype=dtype),
        torch.arange(intrinsics.width, dtype=dtype),
        indexing="ij",
    )
    return u, v


def backproject(
    depth: torch.Tensor, intrinsics: Intrinsics, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Camera-frame points of the valid pixels of a z-depth image.

    A pixel is valid when its depth is positive and, if ``mask`` is given, the
    mask is true there. Points come in row-major pixel order.

    Args:
        depth: ``(H, W)`` camera-space z in metres, 0 where empty; differentiable.
        intrinsics: The camera; its size must be ``(W, H)``.
        mask: Optional ``(H, W)`` boolean (or 0/1) selection.

    Returns:
        ``(M, 3)`` points ``((u - cx) z / fx, (v - cy) z / fy, z)``, dtype of ``depth``.

    Raises:
        InputError: wrong shape or dtype, NaN/inf or negative depth, mask shape mismatch.
    """
    check_tensor(depth, "depth")
    if depth.dim() != 2:
        raise InputError(f"depth must be a 2D (H, W) image, got shape {tuple(depth.shape)}")
    intrinsics.check_image(depth)
    check_finite(depth, "depth")
    if bool((depth < 0).any()):
        raise InputError("depth has negative values; depth is camera-space z in metres, 0 = empty")
    valid = depth > 0
    if mask is not None:
        if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != tuple(depth.shape):
            got = tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise InputError(f"mask must have the depth's shape {tuple(depth.shape)}, got {got}")
        valid = valid & mask.bool()
    rows, cols = torch.nonzero(valid, as_tuple=True)
    z = depth[rows, cols]
    x = (cols.to(depth.dtype) - intrinsics.cx) * z / intrinsics.fx
    y = (rows.to(depth.dtype) - intrinsics.cy) * z / intrinsics.fy
    return torch.stack((x, y, z), dim=-1)


def project(points: torch.Tensor, intrinsics: Intrinsics) -> torch.Tensor:
    """Continuous pixel coordinates of camera-frame points.

    Args:
        points: ``(..., 3)`` camera-frame points with ``z > 0``; differentiable.
        intrinsics: The camera.

    Returns:
        ``(..., 2)`` coordinates ``(u, v) = (fx x / z + cx, fy y / z + cy)``; integer
        values are pixel centres.

    Raises:
        InputError: a point has ``z <= 0`` (behind or on the camera plane) or is not finite.
    """
    check_tensor(points, "points", (3,))
    check_finite(points, "points")
    z = points[..., 2]
    if bool((z <= 0).any()):
        raise InputError("points: cannot project points with z <= 0 (behind the camera)")
    u = intrinsics.fx * points[..., 0] / z + intrinsics.cx
    v = intrinsics.fy * points[..., 1] / z + intrinsics.cy
    return torch.stack((u, v), dim=-1)
