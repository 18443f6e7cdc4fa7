"""Category shapes: procedural families, templates (mean shapes) and the category registry.

>>> instance = make_instance("mug", seed=3)   # a mug in the NOCS object frame
>>> mesh = template("bottle")                 # the bottle template (mean parameters)

Meshes are closed, manifold and outward-oriented, between 1k and 5k faces, in the
NOCS object frame: bounding-box centred, +y up, bounding-box diagonal 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import torch

from catpose.geometry import TriangleMesh, normalize_to_unit_diagonal
from catpose.shapes.families import FAMILIES, SPLITS
from catpose.shapes.registry import CATEGORIES, CATEGORY_INFO, CategoryInfo, category_info

__all__ = [
    "CATEGORIES",
    "CATEGORY_INFO",
    "CategoryInfo",
    "category_info",
    "ShapeInstance",
    "make_instance",
    "SPLITS",
    "template",
    "metric_scale",
    "handle_region",
]


@dataclass(frozen=True)
class ShapeInstance:
    """A sampled instance: its normalised mesh, category, parameters and seed.

    ``centre`` and ``diagonal`` undo the NOCS normalisation:
    ``family_coordinates = mesh.vertices * diagonal + centre``.
    """

    mesh: TriangleMesh
    category: str
    params: object
    seed: int | None
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    diagonal: float = 1.0


MIN_FACES, MAX_FACES = 1000, 5000


def _normalised(mesh) -> tuple[TriangleMesh, tuple[float, float, float], float]:
    """NOCS frame (bbox centred, diagonal 1), refined to at least ``MIN_FACES`` faces.

    Coarse meshes (boxes, cylinders) are refined by splitting long edges (shared edges
    split alike, so the mesh stays closed) until the face count is in range: DeformNet
    needs vertices spread over the surface, not only at box corners.
    """
    import trimesh

    vertices, centre, diagonal = normalize_to_unit_diagonal(
        torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float64)
    )
    v, f = vertices.numpy(), np.asarray(mesh.faces)
    max_edge = 0.2
    while len(f) < MIN_FACES:
        v, f = trimesh.remesh.subdivide_to_size(
            vertices.numpy(), np.asarray(mesh.faces), max_edge=max_edge
        )
        max_edge *= 0.8
    if len(f) > MAX_FACES:  # pragma: no cover - the families stay below it
        raise RuntimeError(f"shape has {len(f)} faces, more than {MAX_FACES}")
    normalised = TriangleMesh(
        torch.as_tensor(v, dtype=torch.float32), torch.as_tensor(f, dtype=torch.int64)
    )
    return normalised, tuple(float(c) for c in centre), float(diagonal)


def make_instance(category: str, seed: int, split: str = "all") -> ShapeInstance:
    """A random instance of ``category`` (same seed and split, same mesh).

    Args:
        category: One of :data:`CATEGORIES`.
        seed: Random seed.
        split: ``"all"`` (the whole family), ``"train"`` or ``"test"``: the held-out part
            of the family's parameter space (:data:`~catpose.shapes.families.SPLITS`), whose
            shapes are parameter combinations that ``train`` instances never have.
    """
    info = category_info(category)
    family = FAMILIES[info.name]
    params = family.sample(np.random.default_rng(int(seed)), split)
    mesh, centre, diagonal = _normalised(params.build())
    return ShapeInstance(mesh, info.name, params, int(seed), centre, diagonal)


@cache
def _template(name: str) -> TriangleMesh:
    from catpose.shapes.shipped import load_template

    return load_template(name)


def template(category: str) -> TriangleMesh:
    """The category template: the family at the midpoint of every parameter range.

    Read from the mesh shipped with the package (``catpose/shapes/templates/``), not
    rebuilt: the boolean unions that build it triangulate differently from one
    manifold3d release to the next, and a template must be the same mesh everywhere.
    ``python -m catpose.shapes.shipped write`` (``make templates``) regenerates the files.
    The mesh is cached: the same object every call (do not modify it in place).
    """
    return _template(category_info(category).name)


def metric_scale(mesh: TriangleMesh, category: str, rng: np.random.Generator) -> float:
    """A realistic metric scale (bounding-box diagonal, metres) for a normalised mesh.

    Draws the category's real-world height, width or largest extent (its
    :attr:`~catpose.shapes.CategoryInfo.size_axis`) uniformly from its range and converts
    it to the diagonal through the mesh's own proportions.
    """
    info = category_info(category)
    extents = mesh.vertices.max(0).values - mesh.vertices.min(0).values
    axis = {"x": 0, "y": 1}.get(info.size_axis)
    extent = float(extents[:2].max() if axis is None else extents[axis])
    size = float(rng.uniform(*info.height_range))
    return size / extent


def handle_region(instance: ShapeInstance, points: np.ndarray) -> np.ndarray:
    """Which object-frame points of a mug lie on its handle (outside the cup's radius).

    Args:
        instance: A mug instance.
        points: ``(N, 3)`` points in the instance's normalised object frame.

    Returns:
        ``(N,)`` bool.
    """
    if instance.category != "mug" or instance.params is None:
        return np.zeros(len(points), dtype=bool)
    family = np.asarray(points, dtype=np.float64) * instance.diagonal + np.asarray(instance.centre)
    radial = np.hypot(family[:, 0], family[:, 2])  # the cup's axis is the family's y axis
    cup = instance.params.outer_radius(family[:, 1])
    return radial > cup * 1.02 + 1e-3
