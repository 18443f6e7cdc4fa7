"""Shape metric: Chamfer distance (x1e-3) between meshes in the normalised object frame."""

from __future__ import annotations

import torch

from catpose.geometry import TriangleMesh, chamfer_distance, sample_surface

__all__ = ["shape_chamfer"]


def shape_chamfer(predicted, truth: TriangleMesh, points: int = 4096, seed: int = 0) -> float:
    """Chamfer distance x 1e3 (sum of the two mean squared nearest-neighbour distances)
    between ``points`` area-uniform surface samples of each mesh, both in the normalised
    object frame (the paper's CD x1e-3 convention). ``predicted`` may be a
    :class:`~catpose.models.PointTemplate` (its points are used directly)."""
    generator = torch.Generator().manual_seed(seed)
    if predicted.faces is None:  # a point template (Ours-P): its points as they are
        a = predicted.vertices.double()
    else:
        a = sample_surface(predicted.vertices.double(), predicted.faces, points, generator)
    b = sample_surface(truth.vertices.double(), truth.faces, points, generator)
    return 1e3 * float(chamfer_distance(a, b))
