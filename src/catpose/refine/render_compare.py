"""Test-time render-and-compare refinement (``ours+rc``, beyond the paper).

Starting from a pose, optimise a scale, rotation and translation correction with Adam
against the observation: the posed mesh is rendered in the object's crop by a
differentiable renderer, lifted to points and compared with the observed points by the
coverage-weighted geometric-consistency Chamfer (the training loss). Stops after ``iterations`` or when
the loss has not improved by 1 % for ``patience`` iterations; returns the best pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from catpose.geometry import Similarity, TriangleMesh, axis_angle_to_matrix
from catpose.losses import geometric_consistency_loss

__all__ = ["RefineResult", "render_and_compare"]


@dataclass(frozen=True)
class RefineResult:
    """Attributes: the refined pose, the loss history, iterations run."""

    similarity: Similarity
    losses: list[float]
    iterations: int


def render_and_compare(
    pose: Similarity,
    mesh: TriangleMesh,
    observed: torch.Tensor,
    crop_renderer,
    iterations: int = 40,
    rotation_lr: float = 0.01,
    translation_lr: float = 0.0015,
    scale_lr: float = 0.01,
    patience: int = 6,
    seed: int = 0,
) -> RefineResult:
    """Refine ``pose`` of ``mesh`` (normalised frame) to ``(N, 3)`` observed points.

    Args:
        pose: Starting object-to-camera similarity.
        mesh: The (deformed) mesh.
        observed: Camera-frame observed points.
        crop_renderer: A :class:`~catpose.render.crops.ObjectCropRenderer`.
        iterations: Most Adam steps.
        rotation_lr, translation_lr, scale_lr: Step sizes (radians, metres, log-scale).
        patience: Steps without a 1 % improvement before stopping.
        seed: Monte Carlo seed of the renders.
    """
    pose = pose.to(torch.float64)
    observed = observed.double()
    renderer, camera, window = crop_renderer.prepare(observed)
    vertices, faces = mesh.vertices.double(), mesh.faces
    omega = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    log_scale = torch.zeros((), dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.Adam(
        [
            {"params": [omega], "lr": rotation_lr},
            {"params": [shift], "lr": translation_lr},
            {"params": [log_scale], "lr": scale_lr},
        ]
    )

    def current() -> Similarity:
        rotation = pose.rotation @ axis_angle_to_matrix(omega)
        return Similarity(pose.scale * torch.exp(log_scale), rotation, pose.translation + shift)

    best_loss, best_pose, losses, stall = float("inf"), pose, [], 0
    step = 0
    for step in range(1, iterations + 1):
        candidate = current()
        loss = geometric_consistency_loss(
            renderer, candidate.apply(vertices), faces, observed, camera, window, seed=seed + step
        ).loss
        value = float(loss.detach())
        losses.append(value)
        if value < best_loss * 0.99:
            best_loss, best_pose, stall = value, candidate.detach(), 0
        else:
            stall += 1
            if stall >= patience:
                break
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return RefineResult(best_pose, losses, step)
