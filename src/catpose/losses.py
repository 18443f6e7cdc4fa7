"""The training losses (the paper's Eqs. for L_df and L_pose; weights in REFERENCE).

Deformation stage: ``L_df = 3 L_cd + 0.1 L_lap + 0.01 L_nc`` with the Chamfer distance
between the deformed template and the object's coarse point cloud, the mesh Laplacian
loss and the normal consistency loss. Registration stage: ``L_pose = 10 L_geo + 0.1
L_wcorr`` with the geometric-consistency Chamfer between points lifted from the
rendered depth of the posed deformed mesh and the observed points, and the weighted
correspondence loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from catpose.errors import InputError
from catpose.geometry import (
    Intrinsics,
    Similarity,
    chamfer_distance,
    laplacian_loss,
    nearest_neighbors,
    normal_consistency_loss,
)
from catpose.render.base import DepthRenderer, Window
from catpose.render.lift import lift_weighted

__all__ = [
    "DeformLossWeights",
    "RegisterLossWeights",
    "chamfer_loss",
    "mesh_laplacian_loss",
    "normal_consistency",
    "weighted_correspondence_loss",
    "geometric_consistency_loss",
    "GeometricConsistency",
    "coverage_weighted_chamfer",
    "correspondence_contrastive_loss",
]


def coverage_weighted_chamfer(
    rendered: torch.Tensor, coverage: torch.Tensor, observed: torch.Tensor
) -> torch.Tensor:
    """Chamfer between lifted rendered points and observed points, each rendered point
    weighted by its pixel's coverage.

    The positions of points lifted at fixed pixels move only with their depth, so a plain
    Chamfer on them is blind to silhouette motion (sideways moves change which pixels are
    covered, not where their points are). Weighting the rendered-to-observed term by the
    (differentiable) coverage puts that motion back: growing coverage where the rendered
    surface meets the observation lowers the loss.

    Args:
        rendered: ``(R, 3)`` lifted points.
        coverage: ``(R,)`` their coverage in ``(0, 1]``.
        observed: ``(N, 3)``.
    """
    to_observed = nearest_neighbors(rendered, observed).distances[..., 0]
    forward = (coverage * to_observed).sum() / coverage.sum().clamp_min(1e-9)
    backward = nearest_neighbors(observed, rendered).distances[..., 0].mean()
    return forward + backward


@dataclass
class DeformLossWeights:
    """``L_df = chamfer * L_cd + laplacian * L_lap + normal * L_nc`` (paper: 3, 0.1, 0.01)."""

    chamfer: float = 3.0
    laplacian: float = 0.1
    normal: float = 0.01


@dataclass
class RegisterLossWeights:
    """``L_pose = geometric * L_geo + correspondence * L_wcorr`` (paper: 10, 0.1)."""

    geometric: float = 10.0
    correspondence: float = 0.1


def chamfer_loss(points: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_cd: symmetric mean squared nearest-neighbour distance, ``(..., N, 3)`` vs
    ``(..., M, 3)`` -> ``(...)``."""
    return chamfer_distance(points, target)


def mesh_laplacian_loss(
    template_vertices: torch.Tensor,
    deformed_vertices: torch.Tensor,
    faces: torch.Tensor,
    laplacian: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_lap between the template ``(..., V, 3)`` and its deformation ``(..., V, 3)``."""
    return laplacian_loss(template_vertices, deformed_vertices, faces, laplacian)


def normal_consistency(
    vertices: torch.Tensor, faces: torch.Tensor, adjacency: torch.Tensor | None = None
) -> torch.Tensor:
    """L_nc of ``(..., V, 3)`` vertices: mean ``1 - cos`` of adjacent face normals."""
    return normal_consistency_loss(vertices, faces, adjacency)


def weighted_correspondence_loss(
    similarity: Similarity,
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    weights: torch.Tensor,
) -> torch.Tensor:
    """L_wcorr = (1/K) sum_i w_i |q_i - (s R p_i + t)|^2.

    Args:
        similarity: Batch ``(B,)``.
        mesh_points: ``(B, K, 3)`` correspondences' mesh side ``p``.
        observed_points: ``(B, K, 3)`` their observed side ``q``.
        weights: ``(B, K)``.

    Returns:
        ``(B,)``.
    """
    residual = ((similarity.apply(mesh_points) - observed_points) ** 2).sum(-1)
    return (weights * residual).mean(-1)


def correspondence_contrastive_loss(
    mesh_features: torch.Tensor,
    observed_features: torch.Tensor,
    mesh_points: torch.Tensor,
    observed_object_points: torch.Tensor,
    radius: float,
    temperature: float,
) -> torch.Tensor:
    """Multi-positive InfoNCE on features of points whose correspondence is known.

    Observed point ``j`` (object-frame place ``x_j``) should be nearest in feature space
    to the mesh points within ``radius`` of ``x_j``; each mesh point with an observed
    point within ``radius`` (a visible one) should be nearest to those. For each query,
    ``-log(sum over positives / sum over all)`` of ``exp(<f_p, f_q> / temperature)``; the
    two directions are averaged.

    Args:
        mesh_features: ``(B, M, C)`` L2-normalised.
        observed_features: ``(B, N, C)`` L2-normalised.
        mesh_points: ``(B, M, 3)`` object frame.
        observed_object_points: ``(B, N, 3)`` the observed points' places on the mesh,
            object frame.
        radius: Positive-pair radius (object units); each query's nearest point is a
            positive too, so no query is left without one.
        temperature: Softmax temperature.

    Returns:
        ``(B,)``.
    """
    if temperature <= 0 or radius <= 0:
        raise InputError("the contrastive loss needs a positive radius and temperature")
    distance = torch.cdist(mesh_points, observed_object_points.to(mesh_points))  # (B, M, N)
    positive = distance <= radius
    positive |= distance == distance.amin(dim=1, keepdim=True)  # nearest mesh point of each q
    logits = (mesh_features @ observed_features.transpose(1, 2)) / temperature
    # a finite fill: rows without positives must not backpropagate exp(-inf + inf) = NaN
    far = -1e4
    # observed -> mesh: every observed point has a positive
    masked = logits.masked_fill(~positive, far)
    to_mesh = torch.logsumexp(logits, dim=1) - torch.logsumexp(masked, dim=1)  # (B, N)
    # mesh -> observed: only mesh points that are seen
    near = distance <= radius
    visible = near.any(dim=2)  # (B, M)
    to_observed = torch.logsumexp(logits, dim=2) - torch.logsumexp(
        logits.masked_fill(~near, far), dim=2
    )
    to_observed = torch.where(visible, to_observed, torch.zeros_like(to_observed))
    seen = visible.sum(dim=1).clamp_min(1)
    return 0.5 * (to_mesh.mean(dim=1) + to_observed.sum(dim=1) / seen)


@dataclass(frozen=True)
class GeometricConsistency:
    """One object's L_geo and what it was computed from.

    Attributes:
        loss: Scalar Chamfer between the lifted rendered points and the observed points.
        rendered_points: ``(R, 3)`` points lifted from the rendered depth.
        empty: Nothing was rendered in the window (the loss then falls back to the
            Chamfer of the posed mesh vertices, which still carries a gradient).
    """

    loss: torch.Tensor
    rendered_points: torch.Tensor
    empty: bool


def geometric_consistency_loss(
    renderer: DepthRenderer,
    camera_vertices: torch.Tensor,
    faces: torch.Tensor,
    observed_points: torch.Tensor,
    intrinsics: Intrinsics,
    window: Window | None = None,
    seed: int | None = None,
    min_points: int = 8,
) -> GeometricConsistency:
    """L_geo: render the posed mesh, lift its depth to points, Chamfer to the observation
    (coverage-weighted: :func:`coverage_weighted_chamfer`).

    Args:
        renderer: A :class:`~catpose.render.DepthRenderer` for ``intrinsics``.
        camera_vertices: ``(V, 3)`` posed deformed mesh, camera frame (metres).
        faces: ``(F, 3)``.
        observed_points: ``(N, 3)`` observed points, camera frame.
        intrinsics: The renderer's camera.
        window: The crop to render (default: the whole image).
        seed: Monte Carlo seed of the render.
        min_points: Fewer lifted points than this counts as an empty render.

    Returns:
        :class:`GeometricConsistency`.
    """
    if observed_points.dim() != 2 or observed_points.shape[0] == 0:
        raise InputError(
            f"observed_points must be (N, 3), N > 0; got {tuple(observed_points.shape)}"
        )
    out = renderer.render(camera_vertices, faces, seed=seed, window=window)
    lifted = lift_weighted(out.depth, out.mask, intrinsics, min_coverage=1e-3, window=out.window)
    rendered = lifted.points
    observed = observed_points.to(rendered.dtype)
    if rendered.shape[0] < min_points:
        fallback = chamfer_distance(camera_vertices.to(observed.dtype), observed)
        return GeometricConsistency(fallback, rendered, True)
    loss = coverage_weighted_chamfer(rendered, lifted.weights.to(rendered.dtype), observed)
    return GeometricConsistency(loss, rendered, False)
