"""The paper's ablation variants.

- **Ours-P** (point-based template): the category template represented by 2048 points
  sampled from its surface instead of its mesh vertices; DeformNet moves the points, no
  mesh losses apply and registration uses the moved points directly
  (:func:`template_points`).
- **No registration**: a direct-regression pose head on the global features of the
  two clouds (:class:`DirectPoseRegressor`) replaces correspondence fitting.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from catpose.geometry import Similarity, rotation_6d_to_matrix, sample_surface
from catpose.models.pointnet2 import PointNet2, PointNet2Config
from catpose.models.registration import normalise_cloud
from catpose.shapes import template

__all__ = [
    "POINT_TEMPLATE_SIZE",
    "PointTemplate",
    "template_points",
    "as_point_template",
    "DirectPoseRegressor",
]

POINT_TEMPLATE_SIZE = 2048


@dataclass(frozen=True)
class PointTemplate:
    """A template made of points only (Ours-P): ``vertices (P, 3)``, no faces. Functions
    that take a mesh and only need its vertices accept it; renderers need the point
    renderer (``faces=None``)."""

    vertices: torch.Tensor
    faces: None = None


def surface_points(vertices, faces, n: int, generator: torch.Generator) -> torch.Tensor:
    """``n`` area-uniform points on a mesh, or ``n`` random points (with replacement) of a
    point template (``faces`` None, Ours-P)."""
    if faces is None:
        index = torch.randint(vertices.shape[0], (n,), generator=generator)
        return vertices[index.to(vertices.device)]
    return sample_surface(vertices, faces, n, generator)


def as_point_template(mesh, n: int = POINT_TEMPLATE_SIZE, seed: int = 0) -> PointTemplate:
    """``n`` area-uniform surface points of a mesh as a :class:`PointTemplate`."""
    if getattr(mesh, "faces", None) is None:
        return PointTemplate(mesh.vertices)
    generator = torch.Generator().manual_seed(seed)
    return PointTemplate(sample_surface(mesh.vertices.double(), mesh.faces, n, generator).float())


def template_points(category: str, n: int = POINT_TEMPLATE_SIZE, seed: int = 0) -> torch.Tensor:
    """The Ours-P template: ``(n, 3)`` float32 points sampled uniformly (by area) from the
    category template's surface, in the normalised object frame (deterministic by seed)."""
    mesh = template(category)
    generator = torch.Generator().manual_seed(seed)
    return sample_surface(mesh.vertices.double(), mesh.faces, n, generator).float()


class DirectPoseRegressor(nn.Module):
    """Regresses the similarity from global PointNet++ features (the no-registration row).

    Both clouds are normalised as in :class:`~catpose.models.RegistrationNet`; an MLP on
    their concatenated global features predicts a 6D rotation, a translation (in units
    of the observed cloud's bbox diagonal, from its centroid) and a log scale ratio
    (metric diagonal over the observed cloud's diagonal).

    Args:
        backbone: The PointNet++ (shared by the two clouds).
        hidden: MLP hidden width.
    """

    def __init__(self, backbone: PointNet2Config | None = None, hidden: int = 256):
        super().__init__()
        self.backbone = PointNet2(backbone)
        width = 2 * self.backbone.abstraction[-1].out_channels
        self.head = nn.Sequential(
            nn.Linear(width, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 10),
        )
        with torch.no_grad():  # start at the identity rotation, zero offset, unit ratio
            self.head[-1].weight.mul_(1e-2)
            self.head[-1].bias.copy_(torch.tensor([1.0, 0, 0, 0, 1, 0, 0, 0, 0, 0]))

    def forward(self, mesh_points: torch.Tensor, observed_points: torch.Tensor) -> Similarity:
        """``(B, M, 3)`` mesh points, ``(B, N, 3)`` observed points -> Similarity ``(B,)``."""
        _, g_mesh = self.backbone(normalise_cloud(mesh_points))
        _, g_obs = self.backbone(normalise_cloud(observed_points))
        out = self.head(torch.cat([g_mesh, g_obs], dim=-1))
        centre = observed_points.mean(dim=1)
        diagonal = (observed_points.amax(1) - observed_points.amin(1)).norm(dim=-1)
        rotation = rotation_6d_to_matrix(out[:, :6])
        translation = centre + diagonal[:, None] * out[:, 6:9]
        scale = diagonal * torch.exp(out[:, 9])
        return Similarity(scale, rotation, translation)
