"""Test-time render-and-compare refinement (``ours+rc``, beyond the paper).

Starting from a pose, optimise a scale, rotation and translation correction with Adam
against the observation: the posed mesh is rendered in the object's crop by a
differentiable renderer, lifted to points and compared with the observed points by the
coverage-weighted geometric-consistency Chamfer (the training loss). Stops after ``iterations`` or when
the loss has not improved by 1 % for ``patience`` iterations; returns the best pose.
Given the up axis (the supporting plane's normal) the rotation correction is a turn about
it only, so an upright start stays upright.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from catpose.errors import InputError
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
    axis: torch.Tensor | None = None,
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
        axis: ``(3,)`` camera-frame direction: the rotation is corrected only by a turn
            about it (through the object's origin); None corrects it freely.

    Raises:
        InputError: ``axis`` is not a non-zero ``(3,)`` vector.
    """
    if axis is not None and (axis.shape != (3,) or not float(axis.double().norm()) > 1e-12):
        raise InputError(f"axis must be a non-zero (3,) vector, got {axis.tolist()}")
    pose = pose.to(torch.float64)
    observed = observed.double()
    renderer, camera, window = crop_renderer.prepare(observed)
    vertices, faces = mesh.vertices.double(), mesh.faces
    if axis is not None:  # the turn's axis in the object frame, where the correction acts
        local_axis = pose.rotation.T @ (axis.double() / axis.double().norm())
        angle = torch.zeros((), dtype=torch.float64, requires_grad=True)
    else:
        angle = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    shift = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    log_scale = torch.zeros((), dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.Adam(
        [
            {"params": [angle], "lr": rotation_lr},
            {"params": [shift], "lr": translation_lr},
            {"params": [log_scale], "lr": scale_lr},
        ]
    )

    def current() -> Similarity:
        omega = angle * local_axis if axis is not None else angle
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
