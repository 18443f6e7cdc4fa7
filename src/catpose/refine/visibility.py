"""The points of a posed mesh that the camera sees: its rendered depth in the object's
crop, lifted back to camera-frame points."""

from __future__ import annotations

import torch

from catpose.geometry import Affine, Similarity, TriangleMesh

__all__ = ["visible_points"]


@torch.no_grad()
def visible_points(
    crop_renderer, similarity: Similarity | Affine, mesh: TriangleMesh, observed: torch.Tensor
) -> torch.Tensor:
    """Camera-frame points lifted from the rendered depth of the posed mesh.

    Args:
        crop_renderer: An :class:`~catpose.render.crops.ObjectCropRenderer` (its window
            is placed around ``observed``).
        similarity: Object (normalised frame) -> camera pose of ``mesh`` (or an affine
            map: a stretched pose).
        mesh: The mesh, normalised object frame.
        observed: ``(N, 3)`` camera-frame observed points (they place the crop).

    Returns:
        ``(R, 3)`` points, one per covered pixel of the crop (``R`` may be 0).
    """
    from catpose.render.lift import lift

    renderer, camera, window = crop_renderer.prepare(observed)
    out = renderer.render(
        mesh.vertices.to(similarity.dtype), mesh.faces, seed=0, window=window, frame=similarity
    )
    return lift(out.depth, out.mask, camera, window=out.window)
