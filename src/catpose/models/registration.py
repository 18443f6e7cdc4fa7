"""RegistrationNet: correspondence-based similarity estimation (the paper's Sec. 3.3).

Per-point features of the deformed-mesh points and of the observed points come from
a Siamese PointNet++, Linformer self-attention on each cloud and cross-attention
between them, L2-normalised. Matching (:func:`match_features`): every mesh point's
nearest observed point by cosine distance ``D = 1 - <f_p, f_q>``, weighted by the ratio
test ``w = 1 - D(p, q1) / D(p, q2)``; the ``K`` best-weighted pairs are kept. Fitting
(:func:`fit_groups`): ``G`` random groups of ``K_g`` pairs, a weighted Umeyama per group
(batched, float64), and the group with the smallest weighted fitting loss on its own
pairs wins (the paper's selection; the choice is detached, the winner stays
differentiable in the points and the weights), as in UnsupervisedR&R's randomised
subsets.

Both clouds are centred and scaled to unit bounding-box diagonal before the feature
networks (the mesh is in the normalised object frame, the observation in metres);
the fit runs on the original coordinates, so the similarity maps object-frame mesh
points into the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from catpose.errors import InputError
from catpose.geometry import Similarity, gather_points, umeyama
from catpose.models.linformer import LinformerBlock
from catpose.models.pointnet2 import PointNet2, PointNet2Config

__all__ = [
    "RegistrationConfig",
    "RegistrationNet",
    "RegistrationResult",
    "Matches",
    "GroupFit",
    "match_features",
    "fit_groups",
    "register_from_features",
    "normalise_cloud",
]


class Matches(NamedTuple):
    """The ``K`` best correspondences by ratio-test weight.

    Attributes:
        mesh_indices: ``(B, K)`` indices into the mesh points.
        observed_indices: ``(B, K)`` their nearest observed points in feature space.
        weights: ``(B, K)`` ratio-test weights ``1 - D1 / D2`` (differentiable in the
            features), best first.
    """

    mesh_indices: torch.Tensor
    observed_indices: torch.Tensor
    weights: torch.Tensor


class GroupFit(NamedTuple):
    """What :func:`fit_groups` returns.

    Attributes:
        similarity: The winning group's similarity, batch ``(B,)``.
        group_losses: ``(B, G)`` each group's weighted mean squared residual on its own
            pairs (inf where the group was degenerate).
        best_group: ``(B,)`` index of the winner.
        members: ``(B, G, K_g)`` the pairs (indices into ``K``) of every group.
        valid: ``(B,)`` False where every group was degenerate (the similarity is then
            meaningless).
    """

    similarity: Similarity
    group_losses: torch.Tensor
    best_group: torch.Tensor
    members: torch.Tensor
    valid: torch.Tensor


class RegistrationResult(NamedTuple):
    """What :class:`RegistrationNet` returns.

    Attributes:
        similarity: Batched :class:`~catpose.geometry.Similarity` (batch ``(B,)``) mapping
            mesh points (object frame) to the camera frame.
        mesh_points: ``(B, K, 3)`` mesh side of the kept correspondences.
        observed_points: ``(B, K, 3)`` observed side.
        weights: ``(B, K)`` their ratio-test weights.
        group_losses: ``(B, G)`` every group's weighted mean squared residual on its own
            pairs (inf for degenerate groups).
        best_group: ``(B,)`` the chosen group.
        matches: The :class:`Matches` (indices included).
        valid: ``(B,)`` False where every group was degenerate.
    """

    similarity: Similarity
    mesh_points: torch.Tensor
    observed_points: torch.Tensor
    weights: torch.Tensor
    group_losses: torch.Tensor
    best_group: torch.Tensor
    matches: Matches
    valid: torch.Tensor


def match_features(
    mesh_features: torch.Tensor, observed_features: torch.Tensor, k: int, eps: float = 1e-8
) -> Matches:
    """Ratio-test weighted nearest neighbours in feature space, top ``k`` kept.

    Args:
        mesh_features: ``(B, M, C)`` L2-normalised.
        observed_features: ``(B, N, C)`` L2-normalised, ``N >= 2``.
        k: Pairs kept (``k <= M``).
        eps: Guards ``D2 = 0``.

    Returns:
        :class:`Matches`, sorted by weight (descending).
    """
    m, n = mesh_features.shape[1], observed_features.shape[1]
    if n < 2:
        raise InputError("the ratio test needs at least 2 observed points")
    if not 1 <= k <= m:
        raise InputError(f"K must be in [1, {m}] (mesh points), got {k}")
    distance = 1.0 - mesh_features @ observed_features.transpose(1, 2)  # (B, M, N)
    nearest = torch.topk(distance, 2, dim=-1, largest=False)
    d1, d2 = nearest.values[..., 0], nearest.values[..., 1]
    weights = 1.0 - d1 / d2.clamp_min(eps)
    kept = torch.topk(weights, k, dim=-1)
    observed = torch.gather(nearest.indices[..., 0], 1, kept.indices)
    return Matches(kept.indices, observed, kept.values)


def fit_groups(
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    weights: torch.Tensor,
    groups: int,
    group_size: int,
    generator: torch.Generator | None = None,
    estimate_scale: bool = True,
) -> GroupFit:
    """Randomised weighted Procrustes over groups of correspondences.

    Each group is an independent random subset of ``group_size`` of the ``K`` pairs
    (when ``groups * group_size == K`` the groups partition them instead).

    Args:
        mesh_points: ``(B, K, 3)`` source side.
        observed_points: ``(B, K, 3)`` target side.
        weights: ``(B, K)`` non-negative.
        groups: ``G``.
        group_size: ``K_g`` (>= 3).
        generator: Random source of the groups.
        estimate_scale: Fit a scale (else rigid).

    Returns:
        :class:`GroupFit`.
    """
    b, k, _ = mesh_points.shape
    if group_size < 3 or group_size > k or groups < 1:
        raise InputError(
            f"groups need 3 <= K_g <= K and G >= 1; got G={groups}, K_g={group_size}, K={k}"
        )
    device = mesh_points.device
    if groups * group_size == k:
        order = torch.rand((b, k), generator=generator).argsort(dim=-1).to(device)
        members = order.reshape(b, groups, group_size)
    else:
        members = torch.rand((b, groups, k), generator=generator).argsort(dim=-1)[..., :group_size]
        members = members.to(device)
    src = gather_points(mesh_points, members)  # (B, G, K_g, 3)
    dst = gather_points(observed_points, members)
    w = torch.gather(weights[:, None].expand(-1, groups, -1), 2, members)
    fits = umeyama(src, dst, w.clamp_min(0) + 1e-12, estimate_scale, check_degenerate=False)
    with torch.no_grad():  # selection only
        moved = fits.detach().apply(src.detach())  # (B, G, K_g, 3)
        residual = ((moved - dst.detach()) ** 2).sum(-1)
        wg = w.detach().clamp_min(0)
        losses = (wg * residual).sum(-1) / wg.sum(-1).clamp_min(1e-12)
        # a group whose points are (nearly) collinear fits any rotation about their line,
        # and one whose targets coincide fits scale 0: neither may win
        spread = torch.linalg.svdvals(src.detach() - src.detach().mean(dim=-2, keepdim=True))
        spread_target = torch.linalg.svdvals(dst.detach() - dst.detach().mean(dim=-2, keepdim=True))
        usable = (spread[..., 1] > 1e-6 * spread[..., 0]) & (spread_target[..., 1] > 0)
        if estimate_scale:
            usable &= torch.isfinite(fits.scale) & (fits.scale > 1e-9)
        losses = torch.where(torch.isfinite(losses) & usable, losses, torch.inf)
        best = losses.argmin(dim=-1)
    rows = torch.arange(b, device=device)
    chosen = Similarity(
        fits.scale[rows, best], fits.rotation[rows, best], fits.translation[rows, best]
    )
    valid = torch.isfinite(losses.gather(1, best[:, None])[:, 0])
    return GroupFit(chosen, losses, best, members, valid)


def register_from_features(
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    mesh_features: torch.Tensor,
    observed_features: torch.Tensor,
    k: int,
    groups: int,
    group_size: int,
    generator: torch.Generator | None = None,
) -> RegistrationResult:
    """Match by features, fit groups, pick the best (the learned-feature-free half of
    :class:`RegistrationNet`, usable with any features, oracle ones included).

    Args:
        mesh_points: ``(B, M, 3)`` object frame.
        observed_points: ``(B, N, 3)`` camera frame.
        mesh_features: ``(B, M, C)`` L2-normalised.
        observed_features: ``(B, N, C)`` L2-normalised.
        k, groups, group_size: ``K``, ``G``, ``K_g``.
        generator: Random source of the groups.
    """
    matches = match_features(mesh_features, observed_features, min(k, mesh_points.shape[1]))
    src = gather_points(mesh_points, matches.mesh_indices)
    dst = gather_points(observed_points, matches.observed_indices)
    fit = fit_groups(src, dst, matches.weights, groups, group_size, generator)
    return RegistrationResult(
        fit.similarity,
        src,
        dst,
        matches.weights,
        fit.group_losses,
        fit.best_group,
        matches,
        fit.valid,
    )


def normalise_cloud(points: torch.Tensor) -> torch.Tensor:
    """Centre ``(B, N, 3)`` points on their mean and scale to unit bbox diagonal."""
    centre = points.mean(dim=1, keepdim=True)
    diagonal = (points.amax(dim=1) - points.amin(dim=1)).norm(dim=-1).clamp_min(1e-9)
    return (points - centre) / diagonal[:, None, None]


@dataclass
class RegistrationConfig:
    """RegistrationNet's architecture and correspondence settings.

    Attributes:
        backbone: The shared PointNet++.
        feature_dim: Width of the attention blocks and of the output features.
        mesh_points: Longest mesh cloud (Linformer context length).
        observed_points: Longest observed cloud.
        heads: Linformer heads.
        proj_len: Linformer compressed length.
        k: Correspondences kept (``K``).
        train_groups, train_group_size: ``G`` and ``K_g`` in training mode.
        test_groups, test_group_size: ``G`` and ``K_g`` in eval mode.
        seed: Seed of the group sampling when no generator is passed.
    """

    backbone: PointNet2Config = field(default_factory=PointNet2Config)
    feature_dim: int = 128
    mesh_points: int = 1024
    observed_points: int = 1024
    heads: int = 4
    proj_len: int = 64
    k: int = 400
    train_groups: int = 10
    train_group_size: int = 40
    test_groups: int = 100
    test_group_size: int = 4
    seed: int = 0


class RegistrationNet(nn.Module):
    """Estimates the similarity taking deformed-mesh points onto the observed points.

    Args:
        config: Architecture and correspondence settings.
    """

    def __init__(self, config: RegistrationConfig | None = None):
        super().__init__()
        self.config = config = config or RegistrationConfig()
        self.backbone = PointNet2(config.backbone)
        d = config.feature_dim
        self.lift = nn.Linear(self.backbone.out_channels, d)
        self.self_mesh = LinformerBlock(d, config.mesh_points, config.heads, config.proj_len)
        self.self_observed = LinformerBlock(
            d, config.observed_points, config.heads, config.proj_len
        )
        self.cross_mesh = LinformerBlock(d, config.observed_points, config.heads, config.proj_len)
        self.cross_observed = LinformerBlock(d, config.mesh_points, config.heads, config.proj_len)
        self.project = nn.Linear(d, d)

    def features(
        self, mesh_points: torch.Tensor, observed_points: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """L2-normalised per-point features ``(B, M, C)`` and ``(B, N, C)``."""
        for name, value, limit in (
            ("mesh_points", mesh_points, self.config.mesh_points),
            ("observed_points", observed_points, self.config.observed_points),
        ):
            if value.dim() != 3 or value.shape[-1] != 3:
                raise InputError(f"{name} must be (B, N, 3), got {tuple(value.shape)}")
            if value.shape[1] > limit:
                raise InputError(f"{name} has {value.shape[1]} points, more than {limit}")
        b = mesh_points.shape[0]
        if observed_points.shape[0] != b:
            raise InputError("mesh_points and observed_points have different batch sizes")
        m = mesh_points.shape[1]
        if m == observed_points.shape[1]:  # one backbone pass for both clouds
            both = torch.cat([normalise_cloud(mesh_points), normalise_cloud(observed_points)])
            per_point, _ = self.backbone(both)
            fm, fo = self.lift(per_point).split(b)
        else:
            fm = self.lift(self.backbone(normalise_cloud(mesh_points))[0])
            fo = self.lift(self.backbone(normalise_cloud(observed_points))[0])
        fm, fo = self.self_mesh(fm), self.self_observed(fo)
        fm, fo = self.cross_mesh(fm, fo), self.cross_observed(fo, fm)
        return F.normalize(self.project(fm), dim=-1), F.normalize(self.project(fo), dim=-1)

    def forward(
        self,
        mesh_points: torch.Tensor,
        observed_points: torch.Tensor,
        generator: torch.Generator | None = None,
    ) -> RegistrationResult:
        """Register.

        Args:
            mesh_points: ``(B, M, 3)`` points sampled from the deformed mesh (object frame).
            observed_points: ``(B, N, 3)`` observed points (camera frame, metres).
            generator: Random source of the groups (default: seeded by ``config.seed``,
                so outputs are deterministic).

        Returns:
            :class:`RegistrationResult`.
        """
        fm, fo = self.features(mesh_points, observed_points)
        if generator is None:
            generator = torch.Generator().manual_seed(self.config.seed)
        c = self.config
        groups, size = (
            (c.train_groups, c.train_group_size)
            if self.training
            else (c.test_groups, c.test_group_size)
        )
        return register_from_features(
            mesh_points, observed_points, fm, fo, c.k, groups, size, generator
        )
