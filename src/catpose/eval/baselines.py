"""Baselines: the paper's traditional ICP baseline and ICP refinement of our poses.

- :func:`icp_baseline`: the category template registered to the observed points by
  scaled ICP, initialised from the observation's centroid and extent, upright (object
  +y along camera -y: objects stand on a table below the camera's optical axis).

ICP refinement of the network's poses (Ours+ICP) is inference, not a baseline: it lives
in :mod:`catpose.refine`.
"""

from __future__ import annotations

import torch

from catpose.errors import DegenerateInputError
from catpose.geometry import Similarity, TriangleMesh, icp, sample_surface
from catpose.geometry.icp import DEFAULT_MAX_ITERATIONS

__all__ = ["UPRIGHT", "initial_pose", "icp_baseline"]

UPRIGHT = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]], dtype=torch.float64)
"""Object-to-camera rotation of an upright object seen level: object +y = camera -y,
object +z (its front) towards the camera."""


def initial_pose(observed_points: torch.Tensor) -> Similarity:
    """Centroid/extent initialisation: translation the centroid, scale the observation's
    bounding-box diagonal (the template's is 1), rotation :data:`UPRIGHT`."""
    p = observed_points.double()
    if p.shape[0] < 3:
        raise DegenerateInputError(f"ICP needs at least 3 observed points, got {p.shape[0]}")
    diagonal = (p.amax(0) - p.amin(0)).norm()
    return Similarity(diagonal, UPRIGHT.clone(), p.mean(0))


def icp_baseline(
    template: TriangleMesh,
    observed_points: torch.Tensor,
    samples: int = 2048,
    iterations: int = DEFAULT_MAX_ITERATIONS,
    seed: int = 0,
) -> Similarity:
    """Scaled ICP of the category template to ``(N, 3)`` observed points (camera frame).

    Returns:
        The template's object-to-camera similarity.
    """
    generator = torch.Generator().manual_seed(seed)
    model = sample_surface(template.vertices.double(), template.faces, samples, generator)
    return icp(
        model,
        observed_points.double(),
        init=initial_pose(observed_points),
        estimate_scale=True,
        max_iterations=iterations,
    )
