"""PointNet++ (Qi et al. 2017), segmentation form, in plain torch.

Set abstraction: farthest point sampling picks centres, a ball query groups up to
``k`` neighbours of each, a shared MLP runs on ``[neighbour - centre, features]`` and a
max over the group gives the centre's feature; the last level groups everything.
Feature propagation carries features back to the denser level by inverse-distance
weighting of the 3 nearest coarse points, concatenated with the skip features, then
an MLP. Sampling and grouping come from :mod:`catpose.geometry.pointcloud`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from catpose.errors import InputError
from catpose.geometry import ball_query, farthest_point_sampling, gather_points, knn

__all__ = ["SetAbstraction", "FeaturePropagation", "PointNet2Config", "PointNet2"]


def _mlp(widths: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One PointNet++ set-abstraction level.

    Args:
        centres: Centres kept (None: group all points around one centre at the origin of
            the cloud's mean).
        radius: Ball radius.
        group: Points per ball.
        in_channels: Input feature channels (0 for coordinates only).
        widths: Shared-MLP widths.
    """

    def __init__(
        self,
        centres: int | None,
        radius: float,
        group: int,
        in_channels: int,
        widths: tuple[int, ...],
    ):
        super().__init__()
        self.centres, self.radius, self.group = centres, radius, group
        self.mlp = _mlp([in_channels + 3, *widths])
        self.out_channels = widths[-1]

    def forward(
        self, points: torch.Tensor, features: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, N, 3)`` points and ``(B, N, C)`` features -> ``(B, S, 3)``, ``(B, S, C')``."""
        if self.centres is None:
            centres = points.mean(dim=1, keepdim=True)
            grouped = points[:, None] - centres[:, :, None]  # (B, 1, N, 3)
            grouped_features = None if features is None else features[:, None]
        else:
            index = farthest_point_sampling(points, min(self.centres, points.shape[1]))
            centres = gather_points(points, index)
            members = ball_query(centres, points, self.radius, min(self.group, points.shape[1]))
            grouped = (gather_points(points, members) - centres[:, :, None]) / self.radius
            grouped_features = None if features is None else gather_points(features, members)
        x = grouped if grouped_features is None else torch.cat([grouped, grouped_features], -1)
        return centres, self.mlp(x).max(dim=2).values


class FeaturePropagation(nn.Module):
    """One PointNet++ feature-propagation level (3-NN inverse-distance interpolation).

    Args:
        in_channels: Coarse features plus skip features.
        widths: MLP widths.
    """

    def __init__(self, in_channels: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = _mlp([in_channels, *widths])
        self.out_channels = widths[-1]

    def forward(
        self,
        fine_points: torch.Tensor,
        coarse_points: torch.Tensor,
        fine_features: torch.Tensor | None,
        coarse_features: torch.Tensor,
    ) -> torch.Tensor:
        """Interpolate ``(B, S, C)`` coarse features to ``(B, N, C')`` on the fine points."""
        s = coarse_points.shape[1]
        if s == 1:
            interpolated = coarse_features.expand(-1, fine_points.shape[1], -1)
        else:
            near = knn(fine_points, coarse_points, min(3, s))
            weights = 1.0 / (near.distances.detach() + 1e-8)
            weights = weights / weights.sum(dim=-1, keepdim=True)
            interpolated = (gather_points(coarse_features, near.indices) * weights[..., None]).sum(
                2
            )
        x = interpolated if fine_features is None else torch.cat([interpolated, fine_features], -1)
        return self.mlp(x)


@dataclass
class PointNet2Config:
    """PointNet++ segmentation network (sizes for clouds of bbox diagonal about 1).

    Attributes:
        centres: Centres of the sampled set-abstraction levels.
        radii: Their ball radii.
        groups: Their group sizes.
        widths: Per set-abstraction level (the sampled ones, then group-all) MLP widths.
        propagation: Per feature-propagation level (coarsest first) MLP widths.
    """

    centres: tuple[int, ...] = (256, 64)
    radii: tuple[float, ...] = (0.1, 0.2)
    groups: tuple[int, ...] = (32, 32)
    widths: tuple[tuple[int, ...], ...] = ((32, 32, 64), (64, 64, 128), (128, 256))
    propagation: tuple[tuple[int, ...], ...] = ((256, 128), (128, 128), (128, 128))


class PointNet2(nn.Module):
    """Per-point features from a PointNet++ encoder-decoder.

    Args:
        config: Architecture (defaults: :class:`PointNet2Config`).
    """

    def __init__(self, config: PointNet2Config | None = None):
        super().__init__()
        self.config = config = config or PointNet2Config()
        levels = len(config.centres)
        if (
            not (len(config.radii) == len(config.groups) == levels)
            or len(config.widths) != levels + 1
        ):
            raise InputError(
                "PointNet2Config: centres, radii and groups need one entry per sampled level "
                "and widths one more (the group-all level)"
            )
        if len(config.propagation) != levels + 1:
            raise InputError("PointNet2Config: propagation needs one entry per level")
        self.abstraction = nn.ModuleList()
        channels = [0]
        for i in range(levels + 1):
            sampled = i < levels
            sa = SetAbstraction(
                config.centres[i] if sampled else None,
                config.radii[i] if sampled else 1.0,
                config.groups[i] if sampled else 0,
                channels[-1],
                tuple(config.widths[i]),
            )
            self.abstraction.append(sa)
            channels.append(sa.out_channels)
        self.propagation = nn.ModuleList()
        coarse = channels[-1]
        for j in range(levels + 1):
            skip = channels[levels - j]  # the features of the level being propagated to
            fp = FeaturePropagation(coarse + skip, tuple(config.propagation[j]))
            self.propagation.append(fp)
            coarse = fp.out_channels
        self.out_channels = coarse

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encode ``(B, N, 3)`` points.

        Returns:
            ``(per-point features (B, N, C), global feature (B, C_global))``.
        """
        if points.dim() != 3 or points.shape[-1] != 3:
            raise InputError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        xyz, feats = [points], [None]
        for sa in self.abstraction:
            p, f = sa(xyz[-1], feats[-1])
            xyz.append(p)
            feats.append(f)
        global_feature = feats[-1][:, 0]
        current = feats[-1]
        for j, fp in enumerate(self.propagation):
            fine = len(xyz) - 2 - j
            current = fp(xyz[fine], xyz[fine + 1], feats[fine], current)
        return current, global_feature
