"""Random tabletop scenes: objects resting upright on a plane, cameras looking at them.

World frame: the table is the plane y = 0 (+y up), objects stand on it with a random
yaw and do not overlap (their footprint circles are disjoint). Cameras look at a
point on the table from a random distance, elevation and azimuth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from catpose.geometry import Intrinsics, Similarity, TriangleMesh, rotation_about_y
from catpose.scenes.spec import SceneSpec
from catpose.shapes import ShapeInstance, make_instance, metric_scale

__all__ = ["PlacedObject", "Scene", "sample_scene", "look_at", "table_mesh"]


@dataclass(frozen=True)
class PlacedObject:
    """An instance on the table: ``pose`` maps its NOCS frame to the world frame."""

    instance: ShapeInstance
    pose: Similarity

    @property
    def size(self) -> np.ndarray:
        """Metric extents ``(3,)`` of the object (object-frame axes)."""
        v = self.instance.mesh.vertices.double()
        return ((v.max(0).values - v.min(0).values) * self.pose.scale.double()).numpy()


@dataclass(frozen=True)
class Scene:
    """Objects and camera views (each a world->camera similarity with unit scale)."""

    objects: list[PlacedObject]
    cameras: list[Similarity]
    intrinsics: Intrinsics
    seed: int


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> Similarity:
    """The world->camera transform of an OpenCV camera at ``eye`` looking at ``target``
    (``up`` defaults to the world's +y)."""
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)  # x right
    right = right / np.linalg.norm(right)
    down = np.cross(forward, right)  # y down
    rotation = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    translation = -rotation @ eye
    return Similarity(
        torch.tensor(1.0, dtype=torch.float64), torch.tensor(rotation), torch.tensor(translation)
    )


def _place(
    rng: np.random.Generator, radii: list[float], table_radius: float, tries: int = 200
) -> list[np.ndarray]:
    """Disjoint footprint circles on the table, larger objects first."""
    placed: list[tuple[np.ndarray, float]] = []
    order = np.argsort(radii)[::-1]
    centres: dict[int, np.ndarray] = {}
    for index in order:
        r = radii[index]
        for _ in range(tries):
            c = rng.uniform(-table_radius, table_radius, 2)
            if np.linalg.norm(c) + r > table_radius + 0.15:
                continue
            if all(np.linalg.norm(c - other) > r + other_r + 0.005 for other, other_r in placed):
                placed.append((c, r))
                centres[index] = c
                break
    return [centres.get(i) for i in range(len(radii))]


def sample_scene(spec: SceneSpec, seed: int) -> Scene:
    """A random scene (same spec and seed, same scene)."""
    rng = np.random.default_rng(int(seed))
    count = int(rng.integers(spec.objects[0], spec.objects[1] + 1))
    instances, scales, yaws = [], [], []
    for _ in range(count):
        category = spec.categories[int(rng.integers(len(spec.categories)))]
        instance = make_instance(category, int(rng.integers(2**31)), spec.shape_split)
        instances.append(instance)
        scales.append(metric_scale(instance.mesh, category, rng))
        yaws.append(float(rng.uniform(0, 2 * math.pi)))
    radii = []
    for instance, scale in zip(instances, scales, strict=True):
        v = instance.mesh.vertices.double()
        radii.append(float(scale * torch.linalg.norm(v[:, [0, 2]], dim=1).max()))
    centres = _place(rng, radii, spec.table_radius)
    objects = []
    for instance, scale, yaw, centre in zip(instances, scales, yaws, centres, strict=True):
        if centre is None:
            continue
        rotation = rotation_about_y(torch.tensor(yaw, dtype=torch.float64))
        lowest = float(instance.mesh.vertices[:, 1].min()) * scale
        translation = torch.tensor([centre[0], -lowest, centre[1]], dtype=torch.float64)
        objects.append(
            PlacedObject(
                instance,
                Similarity(torch.tensor(scale, dtype=torch.float64), rotation, translation),
            )
        )
    cameras = []
    for _ in range(spec.views):
        distance = rng.uniform(*spec.distance)
        elevation = math.radians(rng.uniform(*spec.elevation_deg))
        azimuth = rng.uniform(0, 2 * math.pi)
        target = np.array([rng.normal(0, 0.03), 0.05, rng.normal(0, 0.03)])
        eye = target + distance * np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.sin(elevation),
                math.cos(elevation) * math.sin(azimuth),
            ]
        )
        cameras.append(look_at(eye, target))
    return Scene(objects, cameras, Intrinsics.parse(spec.intrinsics), int(seed))


def table_mesh(half_size: float = 3.0) -> TriangleMesh:
    """The table plane y = 0 as a (large) quad facing +y."""
    v = torch.tensor(
        [
            [-half_size, 0.0, -half_size],
            [half_size, 0.0, -half_size],
            [half_size, 0.0, half_size],
            [-half_size, 0.0, half_size],
        ],
        dtype=torch.float64,
    )
    return TriangleMesh(v, torch.tensor([[0, 2, 1], [0, 3, 2]]))
