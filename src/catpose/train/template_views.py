"""Template views: label-free correspondence supervision for RegistrationNet.

The rendering loss alone does not train RegistrationNet in a CPU budget (measured:
rotation error stays at chance after 920 steps, because one Adam step moves the pose
discontinuously through top-K membership and group selection). What *is* known without
any label is the deformed template itself: posed at a random upright pose in the
observation's camera, ray cast and back-projected with sensor-like noise, it gives a
partial cloud whose every point has a known place on the template. That trains the
features directly with a contrastive correspondence loss
(:func:`catpose.losses.correspondence_contrastive_loss`), while ``L_geo`` keeps tying
the poses to the real observations.

The pose prior is the ICP baseline's: the object stands upright under a camera looking
down at ``elevation_deg`` (no roll beyond ``roll_deg``), turned by a uniform yaw; it is
placed at the observation's centroid with a scale from the observation's extent, so its
projection and point density resemble the real crop. Nothing here reads a pose label.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import NamedTuple

import torch

from catpose import backend
from catpose.cache import BoundedCache
from catpose.geometry import Intrinsics, Similarity, axis_angle_to_matrix, project
from catpose.render.base import Window
from catpose.render.edge_sampling import MitsubaRayCaster

__all__ = [
    "TemplateViewConfig",
    "TemplateView",
    "sample_view_pose",
    "visible_points",
    "visible_points_posed",
    "render_template_view",
    "POSED_CASTER_CACHE",
]


@dataclass
class TemplateViewConfig:
    """How template views are drawn and weighted.

    Attributes:
        weight: Weight of the contrastive loss in ``L_pose`` (0: the paper's loss only).
        warmup_steps: First steps trained on template views only (no rendering loss);
            a recipe whose ``register.loss`` weights are both 0 trains on them only.
        elevation_deg: ``[min, max]`` camera elevation above the object's ground plane.
        roll_deg: Standard deviation of the camera roll.
        scale_range: ``[min, max]`` of the template's scale over the observation's
            bounding-box diagonal.
        depth_noise: Axial noise (m) at 0.4 m; grows as ``1 + 1.6 (z - 0.4)^2``.
        occlusion: Probability of removing the points beyond a random line through the
            object (up to ``max_occluded`` of them), as another object would.
        max_occluded: Largest removed fraction.
        radius: Positive-pair radius of the contrastive loss (object units).
        temperature: Temperature of the contrastive loss.
    """

    weight: float = 0.0
    warmup_steps: int = 0
    elevation_deg: list[float] = field(default_factory=lambda: [10.0, 80.0])
    roll_deg: float = 5.0
    scale_range: list[float] = field(default_factory=lambda: [1.0, 1.4])
    depth_noise: float = 0.0012
    occlusion: float = 0.3
    max_occluded: float = 0.35
    radius: float = 0.04
    temperature: float = 0.07


class TemplateView(NamedTuple):
    """A rendered view of the (deformed) template.

    Attributes:
        points: ``(N, 3)`` camera-frame points (metres), noisy.
        object_points: ``(N, 3)`` their noise-free places in the object frame.
        pose: The object-to-camera similarity it was rendered at.
    """

    points: torch.Tensor
    object_points: torch.Tensor
    pose: Similarity


def _uniform(low: float, high: float, generator: torch.Generator) -> float:
    return low + (high - low) * float(torch.rand((), generator=generator, dtype=torch.float64))


def _facing_the_camera(rotation: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """``rotation`` turned about the object's +y so that its +z faces the camera."""
    up = rotation[:, 1]
    towards = -centre - (-centre @ up) * up
    if float(towards.norm()) < 1e-9:  # looking straight down the axis: any yaw
        return rotation
    front = towards / towards.norm()
    return torch.stack([torch.linalg.cross(up, front), up, front], dim=1)


def sample_view_pose(
    observed_points: torch.Tensor,
    config: TemplateViewConfig,
    generator: torch.Generator,
    symmetric: bool = False,
) -> Similarity:
    """A random upright pose near an observation.

    Args:
        observed_points: ``(N, 3)`` camera-frame points of the real crop.
        config: The pose prior.
        generator: Random source.
        symmetric: The shape is symmetric about +y: instead of a random yaw, the one
            turning the object's +z towards the camera. Every yaw looks the same, so a
            random one would make the correspondences ambiguous around each ring (and
            soft matches average to the axis, shrinking the fitted scale); the canonical
            one makes them unique, and any yaw is a correct pose for such a shape.

    Returns:
        A float64 object-to-camera :class:`Similarity`.
    """
    p = observed_points.double()
    elevation = math.radians(_uniform(*config.elevation_deg, generator))
    yaw = _uniform(0.0, 2.0 * math.pi, generator)
    roll = math.radians(config.roll_deg) * float(torch.randn((), generator=generator))
    # object +y (up) maps to camera (0, -cos e, -sin e): a camera looking down by e
    rotation = (
        axis_angle_to_matrix(torch.tensor([0.0, 0.0, roll], dtype=torch.float64))
        @ axis_angle_to_matrix(torch.tensor([math.pi + elevation, 0.0, 0.0], dtype=torch.float64))
        @ axis_angle_to_matrix(torch.tensor([0.0, yaw, 0.0], dtype=torch.float64))
    )
    diagonal = float((p.amax(0) - p.amin(0)).norm())
    scale = diagonal * _uniform(*config.scale_range, generator)
    centre = p.mean(0)
    # the visible surface's centroid lies in front of the object's centre
    centre = centre + centre / centre.norm().clamp_min(1e-9) * 0.25 * scale
    if symmetric:
        rotation = _facing_the_camera(rotation, centre)
    return Similarity(torch.tensor(scale, dtype=torch.float64), rotation, centre)


def _occlude(pixels: torch.Tensor, config: TemplateViewConfig, generator) -> torch.Tensor:
    """Keep-mask ``(P,)`` removing the pixels beyond a random line (sometimes)."""
    keep = torch.ones(pixels.shape[0], dtype=torch.bool)
    if pixels.shape[0] < 8 or float(torch.rand((), generator=generator)) >= config.occlusion:
        return keep
    angle = _uniform(0.0, 2.0 * math.pi, generator)
    direction = torch.tensor([math.cos(angle), math.sin(angle)], dtype=torch.float64)
    along = pixels.double() @ direction
    fraction = _uniform(0.05, config.max_occluded, generator)
    threshold = torch.quantile(along, 1.0 - fraction)
    return along <= threshold


_CASTERS: dict[tuple[int, int], MitsubaRayCaster] = {}
POSED_CASTER_CACHE = 512
"""Meshes :func:`render_template_view` keeps loaded in their own frame, by ``cache_key``
(about 0.5 MB each at 3.5k faces)."""
_POSED_CASTERS: BoundedCache[tuple[torch.Tensor, torch.Tensor, MitsubaRayCaster]] = BoundedCache(
    POSED_CASTER_CACHE
)

_EMPTY = (torch.zeros(0, 2, dtype=torch.long), torch.zeros(0, 3, dtype=torch.float64))


def _pixel_box(vertices: torch.Tensor, intrinsics: Intrinsics) -> Window | None:
    """The image pixels around the projection of camera-frame ``vertices`` (None: none)."""
    front = vertices[vertices[:, 2] > 1e-3]
    if front.shape[0] == 0:
        return None
    uv = project(front.double(), intrinsics)
    u0, v0 = (uv.amin(0).floor().long()).tolist()
    u1, v1 = (uv.amax(0).ceil().long()).tolist()
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, intrinsics.width - 1), min(v1, intrinsics.height - 1)
    if u1 < u0 or v1 < v0:
        return None
    return Window(u0, v0, u1 - u0 + 1, v1 - v0 + 1)


def _cast_box(caster, box: Window, intrinsics: Intrinsics, far: float, to_scene=None):
    """One ray through each pixel centre of ``box``, in one Dr.Jit kernel: the covered
    pixels ``(P, 2)`` as (u, v) and their camera-frame hits ``(P, 3)`` float64."""
    with backend.serial_torch():  # torch's idle workers would compete with Dr.Jit's
        hits = caster.primary(
            intrinsics, box, 1, 1e-3, far, 0, with_hits=True, jitter=False, to_scene=to_scene
        )
        pixels = torch.stack((box.x0 + hits.pixel % box.width, box.y0 + hits.pixel // box.width), 1)
        return pixels, hits.direction * hits.depth[:, None]


def visible_points(
    vertices: torch.Tensor, faces: torch.Tensor, intrinsics: Intrinsics
) -> tuple[torch.Tensor, torch.Tensor]:
    """One ray per pixel over the mesh's projected bounding box (pixel centres at integer
    coordinates, as :func:`catpose.geometry.backproject`).

    Training casts one view per crop and step, so unlike
    :func:`catpose.render.raycast_depth` (the whole image, a new Mitsuba scene per call)
    it keeps one BVH per mesh size and casts only the box around the object.

    Args:
        vertices: ``(V, 3)`` camera-frame vertices (metres, in front of the camera).
        faces: ``(F, 3)``.
        intrinsics: The camera.

    Returns:
        ``(pixels (P, 2) int64 as (u, v), points (P, 3) float64)``: the first surface
        hit through each covered pixel.
    """
    key = (int(vertices.shape[0]), int(faces.shape[0]))
    if key not in _CASTERS:
        _CASTERS[key] = MitsubaRayCaster([key])
    caster = _CASTERS[key]
    box = _pixel_box(vertices, intrinsics)
    if box is None:
        return _EMPTY
    caster.update([vertices.detach().float()], [faces])
    return _cast_box(caster, box, intrinsics, 2.0 * float(vertices[:, 2].max()) + 1.0)


def visible_points_posed(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    pose: Similarity,
    intrinsics: Intrinsics,
    cache_key: Hashable,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`visible_points` of ``pose.apply(vertices)``, the mesh kept loaded.

    The object-frame mesh is loaded once per ``cache_key`` (reloaded if its vertices
    change) and the camera rays are mapped into its frame by the inverse pose, so a mesh
    seen at many poses builds its BVH once.

    Args:
        vertices: ``(V, 3)`` object-frame vertices.
        faces: ``(F, 3)``.
        pose: Object-to-camera similarity (float64).
        intrinsics: The camera.
        cache_key: Names the mesh (e.g. the crop it is the deformed template of).

    Returns:
        As :func:`visible_points`.
    """
    posed = pose.apply(vertices.double())
    box = _pixel_box(posed, intrinsics)
    if box is None:
        return _EMPTY
    vertices = vertices.detach().float()
    found = _POSED_CASTERS.get(cache_key)
    same = (
        found is not None
        and found[0].shape == vertices.shape
        and found[1].shape == faces.shape
        and torch.equal(found[0], vertices)
        and torch.equal(found[1], faces)
    )
    if not same:
        caster = MitsubaRayCaster([(int(vertices.shape[0]), int(faces.shape[0]))])
        caster.update([vertices], [faces])
        found = (vertices.clone(), faces.clone(), caster)
        _POSED_CASTERS.put(cache_key, found)
    caster = found[2]
    to_scene = pose.inverse().matrix()[:3]  # camera -> object: [sR | t] of the inverse
    return _cast_box(caster, box, intrinsics, 2.0 * float(posed[:, 2].max()) + 1.0, to_scene)


def render_template_view(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    observed_points: torch.Tensor,
    intrinsics: Intrinsics,
    num_points: int,
    config: TemplateViewConfig,
    generator: torch.Generator,
    symmetric: bool = False,
    min_points: int = 16,
    cache_key: Hashable | None = None,
) -> TemplateView | None:
    """Ray cast the template at a random upright pose in the observation's camera.

    Args:
        vertices: ``(V, 3)`` template (or deformed template) vertices, object frame.
        faces: ``(F, 3)`` its faces.
        observed_points: ``(N, 3)`` the real crop's camera-frame points (placement only).
        intrinsics: The crop's camera.
        num_points: Points returned (drawn with replacement when fewer are visible).
        config: Pose prior and noise.
        generator: Random source.
        symmetric: The category is symmetric about +y (see :func:`sample_view_pose`).
        min_points: Fewer visible pixels than this: ``None`` (out of view).
        cache_key: Names ``vertices`` (e.g. the crop whose frozen deformation it is): the
            mesh then stays loaded in its own frame between calls
            (:func:`visible_points_posed`); the view is the same.

    Returns:
        A :class:`TemplateView`, or ``None`` when too little of it is visible.
    """
    pose = sample_view_pose(observed_points, config, generator, symmetric)
    if cache_key is None:
        pixels, clean = visible_points(pose.apply(vertices.detach().double()), faces, intrinsics)
    else:
        pixels, clean = visible_points_posed(vertices, faces, pose, intrinsics, cache_key)
    clean = clean[_occlude(pixels, config, generator)]
    if clean.shape[0] < min_points:
        return None
    choice = torch.randint(0, clean.shape[0], (num_points,), generator=generator)
    if clean.shape[0] >= num_points:
        choice = torch.randperm(clean.shape[0], generator=generator)[:num_points]
    clean = clean[choice]
    z = clean[:, 2:3]
    sigma = config.depth_noise * (1.0 + 1.6 * (z - 0.4).square())
    noise = torch.randn(clean.shape[0], 1, generator=generator, dtype=torch.float64) * sigma
    noisy = clean * (1.0 + noise / z)  # along the viewing ray, as a depth error is
    return TemplateView(noisy.float(), pose.inverse().apply(clean).float(), pose)
