"""The renderer interface shared by the Mitsuba renderer and the soft rasterizers."""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import torch

from catpose.errors import InputError
from catpose.geometry._checks import check_finite, check_tensor
from catpose.geometry.affine import Affine
from catpose.geometry.camera import Intrinsics
from catpose.geometry.mesh import check_faces
from catpose.geometry.similarity import Similarity

__all__ = [
    "RenderOutput",
    "Window",
    "DepthRenderer",
    "window_around",
    "canonical_transform",
    "check_frame",
    "check_mesh_input",
    "check_mesh_list",
    "posed",
]


class Window(NamedTuple):
    """A rectangle of the full camera image: top-left pixel ``(x0, y0)`` and size."""

    x0: int
    y0: int
    width: int
    height: int

    @classmethod
    def full(cls, intrinsics: Intrinsics) -> Window:
        return cls(0, 0, intrinsics.width, intrinsics.height)

    def crop(self, image: torch.Tensor) -> torch.Tensor:
        """The window's part of a full ``(..., H, W)`` image (zero outside the image)."""
        h, w = image.shape[-2:]
        out = image.new_zeros(image.shape[:-2] + (self.height, self.width))
        xs, ys = max(self.x0, 0), max(self.y0, 0)
        xe, ye = min(self.x0 + self.width, w), min(self.y0 + self.height, h)
        if xe > xs and ye > ys:
            out[..., ys - self.y0 : ye - self.y0, xs - self.x0 : xe - self.x0] = image[
                ..., ys:ye, xs:xe
            ]
        return out


class RenderOutput(NamedTuple):
    """A rendered depth image (of a window of the camera image).

    Attributes:
        depth: ``(H, W)`` camera-space z in metres, the coverage-weighted mean over the
            pixel of every surface hit, 0 where nothing was hit.
        mask: ``(H, W)`` coverage in ``[0, 1]`` of the pixel by the rendered (dynamic)
            meshes: 1 inside, fractional on silhouettes, 0 outside.
        coverage: ``(H, W)`` coverage by anything, static geometry included.
        weighted_depth: ``(H, W)`` ``depth * coverage``, the quantity the renderer
            integrates (its silhouette gradient is the most direct).
        window: Which part of the camera image was rendered.
    """

    depth: torch.Tensor
    mask: torch.Tensor
    coverage: torch.Tensor
    weighted_depth: torch.Tensor
    window: Window


@runtime_checkable
class DepthRenderer(Protocol):
    """What the training and evaluation code needs from a renderer."""

    intrinsics: Intrinsics

    def render(
        self,
        vertices: torch.Tensor,
        faces: torch.Tensor | None = None,
        seed: int | None = None,
        window: Window | None = None,
        frame: Similarity | Affine | None = None,
    ) -> RenderOutput:
        """Render camera-frame geometry (metres) to depth; differentiable in ``vertices``.

        ``frame``: an object-to-camera similarity or affine map (a pose with a stretch,
        :meth:`catpose.geometry.Affine.stretched`); ``vertices`` are then object-frame and
        rendered as ``frame.apply(vertices)`` (differentiable in ``frame`` too). A renderer
        may use it to avoid work that only the pose changes (Mitsuba's BVH rebuild)."""
        ...


def check_frame(frame: object) -> None:
    """Raise :class:`InputError` unless ``frame`` is a single (unbatched) Similarity or
    Affine."""
    if not isinstance(frame, Similarity | Affine) or frame.batch_shape != ():
        raise InputError("frame must be a single (unbatched) catpose.geometry.Similarity or Affine")
    if isinstance(frame, Affine) and not bool(torch.linalg.det(frame.linear.detach()) > 0):
        raise InputError("an Affine frame must keep orientation (det of its linear part > 0)")


def posed(vertices, frame: Similarity | Affine | None):
    """``vertices`` (a ``(V, 3)`` tensor or a sequence of them) moved by ``frame``
    (unchanged when it is None): how a renderer without a faster path honours
    ``render(..., frame=)``."""
    if frame is None:
        return vertices
    check_frame(frame)
    if isinstance(vertices, torch.Tensor):
        return frame.apply(vertices.to(frame.dtype))
    return [frame.apply(v.to(frame.dtype)) for v in vertices]


def check_mesh_input(
    vertices: object, faces: object, name: str = "vertices"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a ``(V, 3)`` float vertex tensor and its ``(F, 3)`` faces."""
    check_tensor(vertices, name, (3,))
    if vertices.dim() != 2 or vertices.shape[0] == 0:
        raise InputError(f"{name} must be a non-empty (V, 3) tensor, got {tuple(vertices.shape)}")
    check_finite(vertices, name)
    faces = check_faces(faces, vertices.shape[0])
    if faces.shape[0] == 0:
        raise InputError("faces is empty: nothing to render")
    return vertices, faces


def check_mesh_list(vertices: object, faces: object) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Validate one mesh (tensors) or several (equal-length sequences of tensors).

    Returns:
        ``[(vertices (V, 3), faces (F, 3) int64), ...]``.
    """
    vertex_list = [vertices] if isinstance(vertices, torch.Tensor) else vertices
    face_list = [faces] if isinstance(faces, torch.Tensor) else faces
    if not isinstance(vertex_list, (list, tuple)) or not isinstance(face_list, (list, tuple)):
        raise InputError("vertices and faces must be tensors or sequences of tensors")
    if not vertex_list or len(vertex_list) != len(face_list):
        raise InputError(f"got {len(vertex_list)} vertex tensors but {len(face_list)} face tensors")
    return [
        check_mesh_input(v, f, f"vertices[{i}]")
        for i, (v, f) in enumerate(zip(vertex_list, face_list, strict=True))
    ]


def window_around(
    points: torch.Tensor,
    intrinsics: Intrinsics,
    margin: float = 0.1,
    size: tuple[int, int] | None = None,
) -> Window:
    """A window containing the projection of ``points`` (those in front of the camera).

    Args:
        points: ``(N, 3)`` camera-frame points.
        intrinsics: The camera.
        margin: Extra border as a fraction of the projected extent.
        size: Fixed ``(width, height)``: the window is centred on the projection
            instead (fixed sizes let the renderer reuse compiled kernels).

    Returns:
        The window (it may extend past the image border; renderers handle that).
    """
    with torch.no_grad():
        front = points[points[:, 2] > 1e-6].double()
        if front.shape[0] == 0:
            return Window(0, 0, size[0], size[1]) if size else Window.full(intrinsics)
        u = intrinsics.fx * front[:, 0] / front[:, 2] + intrinsics.cx
        v = intrinsics.fy * front[:, 1] / front[:, 2] + intrinsics.cy
        lo_u, hi_u, lo_v, hi_v = float(u.min()), float(u.max()), float(v.min()), float(v.max())
    if size is not None:
        cu, cv = (lo_u + hi_u) / 2, (lo_v + hi_v) / 2
        return Window(
            int(round(cu - size[0] / 2)), int(round(cv - size[1] / 2)), int(size[0]), int(size[1])
        )
    pad_u, pad_v = margin * (hi_u - lo_u) + 1, margin * (hi_v - lo_v) + 1
    x0 = max(0, int(lo_u - pad_u))
    y0 = max(0, int(lo_v - pad_v))
    x1 = min(intrinsics.width, int(hi_u + pad_u) + 2)
    y1 = min(intrinsics.height, int(hi_v + pad_v) + 2)
    if x1 <= x0 or y1 <= y0:
        return Window(0, 0, 1, 1)
    return Window(x0, y0, x1 - x0, y1 - y0)


def canonical_transform(intrinsics: Intrinsics, window: Window, focal: float) -> torch.Tensor:
    """The linear map taking camera-frame points to the frame of a canonical camera.

    The canonical camera has square pixels of focal length ``focal`` and its
    principal point at the centre of a ``window.width x window.height`` image.
    The map ``p' = A p`` keeps z, and projecting ``p'`` with the canonical camera
    gives exactly the pixel coordinates of ``p`` in the window under
    ``intrinsics``; so one compiled renderer serves every intrinsics and window
    of the same size.

    Returns:
        ``(3, 3)`` float64 matrix ``A``.
    """
    cx0 = window.width / 2 - 0.5
    cy0 = window.height / 2 - 0.5
    a = torch.zeros(3, 3, dtype=torch.float64)
    a[0, 0] = intrinsics.fx / focal
    a[0, 2] = (intrinsics.cx - window.x0 - cx0) / focal
    a[1, 1] = intrinsics.fy / focal
    a[1, 2] = (intrinsics.cy - window.y0 - cy0) / focal
    a[2, 2] = 1.0
    return a
