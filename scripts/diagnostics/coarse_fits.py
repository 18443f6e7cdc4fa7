"""Free per-vertex fits of a category template to coarse clouds (stage 1's loss and
supervision): the label-free shape space the issue-15 diagnostics build on."""

import numpy as np
import torch

from catpose.geometry import chamfer_distance, sample_surface
from catpose.losses import mesh_laplacian_loss, normal_consistency


def fit_template_offsets(
    tpl: dict, clouds: torch.Tensor, steps: int, generator: torch.Generator
) -> np.ndarray:
    """``(B, V, 3)`` offsets of ``tpl`` (a ``_Templates`` entry) fitted to ``(B, M, 3)``
    clouds by Adam (lr 2e-3) on 3 CD + 0.1 Lap + 0.01 NC, all clouds in one batch."""
    V, F = tpl["vertices"], tpl["faces"]
    Vb = V[None].expand(len(clouds), -1, -1)
    D = torch.zeros_like(Vb, requires_grad=True)
    opt = torch.optim.Adam([D], lr=2e-3)
    for _ in range(steps):
        d = Vb + D
        loss = len(clouds) * (
            3 * chamfer_distance(sample_surface(d, F, 1024, generator), clouds).mean()
            + 0.1 * mesh_laplacian_loss(Vb, d, F, tpl["laplacian"]).mean()
            + 0.01 * normal_consistency(d, F, tpl["adjacency"]).mean()
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    return D.detach().numpy()
