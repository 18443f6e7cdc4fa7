"""DeformNet: pose- and scale-invariant template deformation (the paper's Sec. 3.2).

Two 3DGCN encoders (:mod:`catpose.models.gcn3d`) encode the template vertices and the
observed points. The observed cloud contributes its global max-pooled feature (shift-
and scale-invariant, and, by the max over points, insensitive to its orientation) and,
at every encoder layer, its local features: the template's local features query them
through Linformer cross-attention (the *multi-scale geometry enhancement*). A per-vertex
MLP on the enhanced template features (carried back to every vertex) and both global
features regresses offsets ``D``; the deformed template is ``V' = V + D`` in the
normalised object frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from catpose.cache import BoundedCache, content_key
from catpose.errors import InputError
from catpose.geometry.pointcloud import gather_points, knn
from catpose.models.gcn3d import GCN3DEncoder, GCN3DFeatures
from catpose.models.linformer import LinformerBlock

__all__ = ["DeformNetConfig", "DeformNet"]


@dataclass
class DeformNetConfig:
    """DeformNet's architecture.

    Attributes:
        channels: 3DGCN channels of the five encoder layers (both encoders).
        neighbours: 3DGCN kNN size.
        supports: 3DGCN support directions per kernel (the paper's variant uses 1).
        pool_rate: 3DGCN pooling rate.
        observed_points: Longest observed cloud (the Linformer context length at
            layer 0; pooled layers scale down with ``pool_rate``).
        heads: Linformer heads.
        proj_len: Linformer compressed length.
        multiscale: Use the cross-attention enhancement (False: the /MS ablation, the
            template's own local features go to the head).
        head: Hidden widths of the per-vertex offset MLP.
        seed: Seed of the 3DGCN pooling sub-sampling.
    """

    channels: tuple[int, int, int, int, int] = (128, 128, 256, 256, 512)
    neighbours: int = 16
    supports: int = 1
    pool_rate: int = 4
    observed_points: int = 1024
    heads: int = 4
    proj_len: int = 64
    multiscale: bool = True
    head: tuple[int, ...] = field(default=(256, 128))
    seed: int = 0


class DeformNet(nn.Module):
    """Regresses per-vertex offsets of a category template towards an observed object.

    Args:
        config: Architecture (defaults: :class:`DeformNetConfig`).
    """

    def __init__(self, config: DeformNetConfig | None = None):
        super().__init__()
        self.config = config = config or DeformNetConfig()
        kwargs = dict(
            channels=tuple(config.channels),
            neighbours=config.neighbours,
            supports=config.supports,
            pool_rate=config.pool_rate,
            seed=config.seed,
        )
        self.template_encoder = GCN3DEncoder(**kwargs)
        self.observed_encoder = GCN3DEncoder(**kwargs)
        sizes = self.observed_encoder.level_sizes(config.observed_points)
        self.enhance = nn.ModuleList(
            [
                LinformerBlock(c, n, config.heads, config.proj_len)
                for c, n in zip(config.channels, sizes, strict=True)
            ]
            if config.multiscale
            else []
        )
        width = sum(config.channels) + 2 * config.channels[-1]
        # LayerNorm + GELU: with plain ReLUs the head died in training (3-8 % of units
        # active after 200 steps, offsets constant over the vertices to 1e-4).
        layers: list[nn.Module] = [nn.LayerNorm(width)]
        for hidden in config.head:
            layers += [nn.Linear(width, hidden), nn.GELU()]
            width = hidden
        last = nn.Linear(width, 3)
        nn.init.normal_(last.weight, std=1e-3)  # start near the template, not at zero:
        nn.init.zeros_(last.bias)  # a zero layer would stop gradient to the rest
        self.head = nn.Sequential(*layers, last)
        # Inference encodes the same category templates again and again: their features
        # are kept, keyed by the template's contents and the versions of the encoder's
        # weights and buffers (an optimiser step, a load_state_dict, a running-statistics
        # update bump them), used only without autograd.
        self._template_features: BoundedCache[GCN3DFeatures] = BoundedCache(8)

    def encode_template(self, template_vertices: torch.Tensor) -> GCN3DFeatures:
        """The template's 3DGCN features; without autograd, remembered per template (the
        same tensors as encoding it again: the encoder is deterministic)."""
        if torch.is_grad_enabled() or template_vertices.device.type != "cpu":
            return self.template_encoder(template_vertices)
        state = (*self.template_encoder.parameters(), *self.template_encoder.buffers())
        versions = tuple(t._version for t in state)
        key = (content_key(template_vertices), versions, self.training)
        found = self._template_features.get(key)
        if found is None:
            found = self.template_encoder(template_vertices)
            self._template_features.put(key, found)
        return found

    def encode_observed(self, observed_points: torch.Tensor) -> GCN3DFeatures:
        """The observed cloud's 3DGCN features (shift- and scale-invariant)."""
        n = observed_points.shape[1]
        if n > self.config.observed_points:
            raise InputError(
                f"observed_points has {n} points, more than DeformNet's "
                f"observed_points={self.config.observed_points}"
            )
        return self.observed_encoder(observed_points)

    def forward(
        self, template_vertices: torch.Tensor, observed_points: torch.Tensor
    ) -> torch.Tensor:
        """Per-vertex offsets.

        Args:
            template_vertices: ``(B, V, 3)`` template in the normalised object frame.
            observed_points: ``(B, N, 3)`` observed points, any frame, scale and pose
                (``N <= config.observed_points``).

        Returns:
            ``(B, V, 3)`` offsets ``D`` (deformed vertices ``V + D``).
        """
        for name, value in (
            ("template_vertices", template_vertices),
            ("observed_points", observed_points),
        ):
            if value.dim() != 3 or value.shape[-1] != 3:
                raise InputError(f"{name} must be (B, N, 3), got {tuple(value.shape)}")
        if template_vertices.shape[0] != observed_points.shape[0]:
            raise InputError(
                f"batch sizes differ: template_vertices {template_vertices.shape[0]}, "
                f"observed_points {observed_points.shape[0]}"
            )
        b = template_vertices.shape[0]
        # A batch of one category repeats one template: encode it once and share it (the
        # same features, and under autograd the same gradient, as encoding every row).
        shared = b > 1 and bool((template_vertices == template_vertices[:1]).all())
        template = self.encode_template(template_vertices[:1] if shared else template_vertices)
        observed = self.encode_observed(observed_points)
        fine = template.points[0]
        local = []
        for level, (feature, points) in enumerate(
            zip(template.layers, template.points, strict=True)
        ):
            if shared:
                feature = feature.expand(b, -1, -1)
            if self.config.multiscale:
                feature = self.enhance[level](feature, observed.layers[level])
            if points.shape[1] != fine.shape[1]:
                nearest = knn(fine.detach(), points.detach(), 1).indices[..., 0]
                feature = gather_points(feature, nearest.expand(b, -1))
            local.append(feature)
        v = fine.shape[1]
        template_global = template.global_feature.expand(b, -1)
        global_features = torch.cat([template_global, observed.global_feature], dim=-1)
        per_vertex = torch.cat(local + [global_features[:, None, :].expand(-1, v, -1)], dim=-1)
        return self.head(per_vertex)

    def deform(
        self, template_vertices: torch.Tensor, observed_points: torch.Tensor
    ) -> torch.Tensor:
        """The deformed vertices ``V + D``, ``(B, V, 3)``."""
        return template_vertices + self(template_vertices, observed_points)
