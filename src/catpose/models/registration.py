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

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from catpose.errors import ConfigError, InputError
from catpose.geometry import Similarity, gather_points, umeyama
from catpose.models.linformer import LinformerBlock
from catpose.models.pointnet2 import PointNet2, PointNet2Config

__all__ = [
    "RegistrationConfig",
    "RegistrationNet",
    "RegistrationResult",
    "RegistrationFeatures",
    "Matches",
    "GroupFit",
    "match_features",
    "soft_matched_points",
    "fit_groups",
    "register_from_features",
    "normalise_cloud",
    "REFIT_SCALES",
]

REFIT_SCALES = ("symmetric", "least_squares")
"""Choices of :attr:`RegistrationConfig.test_refit_scale`."""


class Matches(NamedTuple):
    """The ``K`` best correspondences by ratio-test weight.

    Attributes:
        mesh_indices: ``(B, K)`` indices into the mesh points.
        observed_indices: ``(B, K)`` their nearest observed points in feature space.
        weights: ``(B, K)`` ratio-test weights ``1 - D1 / D2`` (differentiable in the
            features), best first.
        from_mesh: ``(B, K)`` True for a mesh-to-scene pair (the observed point was
            matched to the mesh point), False for a scene-to-mesh pair.
    """

    mesh_indices: torch.Tensor
    observed_indices: torch.Tensor
    weights: torch.Tensor
    from_mesh: torch.Tensor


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


class RegistrationFeatures(NamedTuple):
    """The L2-normalised per-point features of :class:`RegistrationNet`:
    ``mesh_features (B, M, C)`` and ``observed_features (B, N, C)``."""

    mesh_features: torch.Tensor
    observed_features: torch.Tensor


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
        mesh_features: ``(B, M, C)`` the L2-normalised features matched (None when the
            result was built without them).
        observed_features: ``(B, N, C)``.
    """

    similarity: Similarity
    mesh_points: torch.Tensor
    observed_points: torch.Tensor
    weights: torch.Tensor
    group_losses: torch.Tensor
    best_group: torch.Tensor
    matches: Matches
    valid: torch.Tensor
    mesh_features: torch.Tensor | None = None
    observed_features: torch.Tensor | None = None


def _ratio_nearest(distance: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row of ``(B, R, C)`` distances: the nearest column and ``1 - D1 / D2``."""
    nearest = torch.topk(distance, 2, dim=-1, largest=False)
    d1, d2 = nearest.values[..., 0], nearest.values[..., 1]
    return nearest.indices[..., 0], 1.0 - d1 / d2.clamp_min(eps)


def _repeated(weights: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``(B, C)`` bool: the candidate's ``index`` already occurs in a candidate of larger
    weight (ties broken by position)."""
    order = torch.argsort(weights.detach(), dim=-1, descending=True, stable=True)
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(order.shape[1], device=order.device).expand_as(order))
    size = int(index.max()) + 1
    best = torch.full((index.shape[0], size), order.shape[1], device=index.device, dtype=rank.dtype)
    best.scatter_reduce_(1, index, rank, reduce="amin")
    return torch.gather(best, 1, index) < rank


def _top(weights: torch.Tensor, target: torch.Tensor, k: int, one_to_one: bool) -> torch.Tensor:
    """Indices of the ``k`` best candidates; with ``one_to_one`` a target already taken by
    a better candidate ranks after every distinct one."""
    score = weights
    if one_to_one:
        score = weights.detach() - 3.0 * _repeated(weights, target).to(weights)
    return torch.topk(score, k, dim=-1).indices


def match_features(
    mesh_features: torch.Tensor,
    observed_features: torch.Tensor,
    k: int,
    bidirectional: bool = False,
    one_to_one: bool = False,
    eps: float = 1e-8,
) -> Matches:
    """Ratio-test weighted nearest neighbours in feature space, top ``k`` kept.

    Args:
        mesh_features: ``(B, M, C)`` L2-normalised.
        observed_features: ``(B, N, C)`` L2-normalised, ``N >= 2``.
        k: Pairs kept (``k <= M``; bidirectional: ``ceil(k/2) <= M`` and ``k/2 <= N``).
        bidirectional: Also match every observed point to its nearest mesh point (ratio
            test over the mesh points), as UnsupervisedR&R matches both ways, and keep
            the best ``ceil(k/2)`` mesh-to-scene and ``floor(k/2)`` scene-to-mesh pairs.
        one_to_one: Within a direction, a *target* point taken by a better pair ranks
            after all distinct pairs (duplicates fill up only when fewer than needed).
            Without it, untrained features let one "hub" observed point take every match
            (all targets coincide: scale 0), and training drifts there: a shrunken
            object is the cheapest way to lower the rendering loss of a wrong rotation.
        eps: Guards ``D2 = 0``.

    Returns:
        :class:`Matches`, sorted by weight (descending).
    """
    m, n = mesh_features.shape[1], observed_features.shape[1]
    if n < 2 or (bidirectional and m < 2):
        raise InputError("the ratio test needs at least 2 points on each side")
    k_mesh = (k + 1) // 2 if bidirectional else k
    k_observed = k - k_mesh
    if k < 1 or k_mesh > m or k_observed > n:
        limit = min(2 * m, 2 * n + 1) if bidirectional else m
        raise InputError(f"K must be in [1, {limit}] for {m} mesh and {n} observed points, got {k}")
    distance = 1.0 - mesh_features @ observed_features.transpose(1, 2)  # (B, M, N)
    to_observed, weight_mesh = _ratio_nearest(distance, eps)
    mesh_index = torch.arange(m, device=distance.device).expand_as(to_observed)
    chosen = _top(weight_mesh, to_observed, k_mesh, one_to_one)
    pairs_mesh = [torch.gather(mesh_index, 1, chosen)]
    pairs_observed = [torch.gather(to_observed, 1, chosen)]
    weights = [torch.gather(weight_mesh, 1, chosen)]
    sides = [torch.ones_like(chosen, dtype=torch.bool)]
    if k_observed:
        to_mesh, weight_observed = _ratio_nearest(distance.transpose(1, 2), eps)
        observed_index = torch.arange(n, device=distance.device).expand_as(to_mesh)
        chosen = _top(weight_observed, to_mesh, k_observed, one_to_one)
        pairs_mesh.append(torch.gather(to_mesh, 1, chosen))
        pairs_observed.append(torch.gather(observed_index, 1, chosen))
        weights.append(torch.gather(weight_observed, 1, chosen))
        sides.append(torch.zeros_like(chosen, dtype=torch.bool))
    mesh_side, observed_side, weight, side = (
        torch.cat(x, dim=1) for x in (pairs_mesh, pairs_observed, weights, sides)
    )
    order = torch.argsort(weight.detach(), dim=-1, descending=True, stable=True)
    return Matches(
        torch.gather(mesh_side, 1, order),
        torch.gather(observed_side, 1, order),
        torch.gather(weight, 1, order),
        torch.gather(side, 1, order),
    )


def soft_matched_points(
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    mesh_features: torch.Tensor,
    observed_features: torch.Tensor,
    matches: Matches,
    temperature: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Both sides of the matches, the *matched* side replaced by a soft nearest neighbour.

    A mesh-to-scene pair ``(p, q)`` becomes ``(p, sum_j a_j q_j)`` with
    ``a = softmax(-D(p, .) / temperature)`` over the observed points (and symmetrically
    for scene-to-mesh pairs), so the fitted similarity is differentiable in the
    features through the positions, not only through the ratio-test weights. As the
    temperature goes to 0 this is the hard match.

    Returns:
        ``(src (B, K, 3), dst (B, K, 3))``.
    """
    distance = 1.0 - mesh_features @ observed_features.transpose(1, 2)  # (B, M, N)
    rows = gather_points(distance, matches.mesh_indices)  # (B, K, N): D(p_i, .)
    cols = gather_points(distance.transpose(1, 2), matches.observed_indices)  # (B, K, M)
    soft_dst = torch.softmax(-rows / temperature, dim=-1) @ observed_points.to(rows)
    soft_src = torch.softmax(-cols / temperature, dim=-1) @ mesh_points.to(cols)
    hard_src = gather_points(mesh_points, matches.mesh_indices)
    hard_dst = gather_points(observed_points, matches.observed_indices)
    side = matches.from_mesh[..., None]
    src = torch.where(side, hard_src, soft_src.to(hard_src))
    dst = torch.where(side, soft_dst.to(hard_dst), hard_dst)
    return src, dst


_TETRAHEDRON = torch.tensor(
    [[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]
)


def _well_posed(points: torch.Tensor, ratio: float = 1e-6) -> torch.Tensor:
    """``(..., K, 3)`` -> ``(...)``: the points span more than a line (a similarity fit on
    them is unique)."""
    spread = torch.linalg.svdvals(points - points.mean(dim=-2, keepdim=True))
    return (spread[..., 0] > 1e-12) & (spread[..., 1] > ratio * spread[..., 0])


def _uniform(shape: tuple[int, ...], generator) -> torch.Tensor:
    """Uniform draws of ``shape``; a sequence of generators draws batch row ``i`` from
    generator ``i`` (so a row's groups do not depend on the rest of the batch)."""
    if generator is None or isinstance(generator, torch.Generator):
        return torch.rand(shape, generator=generator)
    if len(generator) != shape[0]:
        raise InputError(f"{len(generator)} generators for a batch of {shape[0]}")
    return torch.stack([torch.rand(shape[1:], generator=g) for g in generator])


def fit_groups(
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    weights: torch.Tensor,
    groups: int,
    group_size: int,
    generator: torch.Generator | Sequence[torch.Generator] | None = None,
    estimate_scale: bool = True,
    consensus: float = 0.0,
    symmetric_refit: bool = False,
) -> GroupFit:
    """Randomised weighted Procrustes over groups of correspondences.

    Each group is an independent random subset of ``group_size`` of the ``K`` pairs
    (when ``groups * group_size == K`` the groups partition them instead).

    With ``consensus > 0`` the groups are hypotheses scored on *all* ``K`` pairs, as in
    RANSAC: a pair is an inlier of a group's fit when its residual, divided by the
    fitted scale, is below ``consensus`` (object units); the group with the largest
    weight of inliers wins (ties: the smaller own residual), and the returned
    similarity is the weighted Procrustes on its inliers. With ``consensus = 0`` the
    group with the smallest weighted residual on its own pairs wins (the paper).

    The refit's least-squares scale is shrunk by the inliers' residual noise (up to
    ``consensus`` of the object's size): measured on 139 development crops of the demo
    model, the boxes of the network alone came out at a median 0.77 of the true volume.
    ``symmetric_refit`` refits with Horn's symmetric scale (:func:`catpose.geometry.umeyama`
    with ``symmetric_scale``), which noise does not shrink.

    Args:
        mesh_points: ``(B, K, 3)`` source side.
        observed_points: ``(B, K, 3)`` target side.
        weights: ``(B, K)`` non-negative.
        groups: ``G``.
        group_size: ``K_g`` (>= 3).
        generator: Random source of the groups (one generator, or one per batch row).
        estimate_scale: Fit a scale (else rigid).
        consensus: Inlier threshold (object units) of consensus selection; 0: the
            paper's selection.
        symmetric_refit: The consensus refit uses the symmetric scale (the groups'
            own fits stay least-squares).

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
        order = _uniform((b, k), generator).argsort(dim=-1).to(device)
        members = order.reshape(b, groups, group_size)
    else:
        members = _uniform((b, groups, k), generator).argsort(dim=-1)[..., :group_size]
        members = members.to(device)
    src = gather_points(mesh_points, members)  # (B, G, K_g, 3)
    dst = gather_points(observed_points, members)
    w = torch.gather(weights[:, None].expand(-1, groups, -1), 2, members)
    usable = _well_posed(src.detach()) & _well_posed(dst.detach())  # (B, G)
    # Degenerate groups (collinear or coincident points) have repeated singular values:
    # their SVD gradient is inf * 0 = NaN even when unused. They are solved on a stand-in
    # tetrahedron instead (finite, never selected) so the batch's backward stays finite.
    stand_in = _stand_in(group_size, src)
    keep = usable[..., None, None]
    src_safe = torch.where(keep, src, stand_in)
    dst_safe = torch.where(keep, dst, stand_in)
    w_safe = torch.where(usable[..., None], w.clamp_min(0) + 1e-12, torch.ones_like(w))
    fits = umeyama(src_safe, dst_safe, w_safe, estimate_scale, check_degenerate=False)
    with torch.no_grad():  # selection only
        moved = fits.detach().apply(src.detach())  # (B, G, K_g, 3)
        residual = ((moved - dst.detach()) ** 2).sum(-1)
        wg = w.detach().clamp_min(0)
        losses = (wg * residual).sum(-1) / wg.sum(-1).clamp_min(1e-12)
        if estimate_scale:
            usable = usable & torch.isfinite(fits.scale) & (fits.scale > 1e-9)
        losses = torch.where(torch.isfinite(losses) & usable, losses, torch.inf)
        if consensus > 0:
            inliers = _inliers(fits.detach(), mesh_points.detach(), observed_points.detach(),
                               consensus)  # fmt: skip
            support = (inliers * weights.detach().clamp_min(0)[:, None]).sum(-1)
            support = torch.where(torch.isfinite(losses), support, -torch.inf)
            # most support first; among equals the smaller own residual
            ranked = support - 1e-9 * losses.clamp_max(1e6).nan_to_num(1e6)
            best = ranked.argmax(dim=-1)
        else:
            best = losses.argmin(dim=-1)
    rows = torch.arange(b, device=device)
    chosen = Similarity(
        fits.scale[rows, best], fits.rotation[rows, best], fits.translation[rows, best]
    )
    valid = torch.isfinite(losses.gather(1, best[:, None])[:, 0])
    if consensus > 0:
        chosen = _refit_on_inliers(
            chosen, valid, mesh_points, observed_points, weights, consensus, estimate_scale,
            symmetric_refit,
        )  # fmt: skip
    return GroupFit(chosen, losses, best, members, valid)


def _inliers(
    fits: Similarity, mesh_points: torch.Tensor, observed_points: torch.Tensor, threshold: float
) -> torch.Tensor:
    """``(B, G, K)`` whether each pair fits each group's similarity (batch ``(B, G)``)
    within ``threshold`` times its scale."""
    moved = fits.apply(mesh_points[:, None])  # (B, G, K, 3)
    residual = (moved - observed_points[:, None]).norm(dim=-1)
    return (residual <= threshold * fits.scale.abs()[..., None]).to(mesh_points.dtype)


def _refit_on_inliers(
    chosen: Similarity,
    valid: torch.Tensor,
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    weights: torch.Tensor,
    threshold: float,
    estimate_scale: bool,
    symmetric_scale: bool = False,
) -> Similarity:
    """Weighted Procrustes of the chosen hypotheses' inliers (kept where too few, or
    degenerate, or ``valid`` is False)."""
    with torch.no_grad():
        batch = Similarity(chosen.scale[:, None], chosen.rotation[:, None],
                           chosen.translation[:, None])  # fmt: skip
        inliers = _inliers(batch, mesh_points.detach(), observed_points.detach(), threshold)[:, 0]
        w = weights.detach().clamp_min(0) * inliers
        src, dst = mesh_points.detach(), observed_points.detach()
        enough = valid & ((w > 0).sum(-1) >= 4)
        enough &= _well_posed_weighted(src, w) & _well_posed_weighted(dst, w)
    if not bool(enough.any()):
        return chosen
    k = mesh_points.shape[1]
    w_safe = torch.where(
        enough[:, None], weights.clamp_min(0) * inliers + 1e-12, torch.ones_like(w)
    )
    src_safe = torch.where(enough[:, None, None], mesh_points, _stand_in(k, mesh_points))
    dst_safe = torch.where(enough[:, None, None], observed_points, _stand_in(k, observed_points))
    refit = umeyama(
        src_safe, dst_safe, w_safe, estimate_scale, check_degenerate=False,
        symmetric_scale=symmetric_scale,
    )  # fmt: skip
    pick = enough[:, None]
    return Similarity(
        torch.where(enough, refit.scale, chosen.scale),
        torch.where(pick[..., None], refit.rotation, chosen.rotation),
        torch.where(pick, refit.translation, chosen.translation),
    )


def _well_posed_weighted(points: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``(B,)`` the weighted points span 3D (not collinear or coincident)."""
    w = weights / weights.sum(-1, keepdim=True).clamp_min(1e-12)
    centre = (w[..., None] * points).sum(-2, keepdim=True)
    centred = (points - centre) * w[..., None].sqrt()
    spread = torch.linalg.svdvals(centred.double())
    return (spread[..., 0] > 1e-9) & (spread[..., 1] > 1e-4 * spread[..., 0])


def _stand_in(count: int, like: torch.Tensor) -> torch.Tensor:
    """``(count, 3)`` well-posed points (a repeated tetrahedron) in ``like``'s dtype and
    device: what degenerate rows are solved on, so their SVD backward stays finite."""
    return torch.cat([_TETRAHEDRON.to(like)] * (count // 4 + 1))[:count]


def register_from_features(
    mesh_points: torch.Tensor,
    observed_points: torch.Tensor,
    mesh_features: torch.Tensor,
    observed_features: torch.Tensor,
    k: int,
    groups: int,
    group_size: int,
    generator: torch.Generator | Sequence[torch.Generator] | None = None,
    bidirectional: bool = False,
    one_to_one: bool = False,
    temperature: float = 0.0,
    consensus: float = 0.0,
    symmetric_refit: bool = False,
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
        bidirectional: Match in both directions (see :func:`match_features`).
        one_to_one: Prefer distinct pairs (see :func:`match_features`).
        temperature: > 0: soft matched positions (:func:`soft_matched_points`);
            0: hard nearest neighbours (the paper).
        consensus: > 0: RANSAC-style group selection (see :func:`fit_groups`).
        symmetric_refit: The consensus refit's scale is the symmetric one.
    """
    m, n = mesh_points.shape[1], observed_points.shape[1]
    limit = min(2 * m, 2 * n + 1) if bidirectional else m
    matches = match_features(
        mesh_features, observed_features, min(k, limit), bidirectional, one_to_one
    )
    if temperature > 0:
        src, dst = soft_matched_points(
            mesh_points, observed_points, mesh_features, observed_features, matches, temperature
        )
    else:
        src = gather_points(mesh_points, matches.mesh_indices)
        dst = gather_points(observed_points, matches.observed_indices)
    fit = fit_groups(
        src, dst, matches.weights, groups, group_size, generator, consensus=consensus,
        symmetric_refit=symmetric_refit,
    )  # fmt: skip
    return RegistrationResult(
        fit.similarity,
        src,
        dst,
        matches.weights,
        fit.group_losses,
        fit.best_group,
        matches,
        fit.valid,
        mesh_features,
        observed_features,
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
        bidirectional: Match in both directions (UnsupervisedR&R); False is the paper's
            mesh-to-scene matching only.
        one_to_one: Within a direction, prefer pairs with distinct targets (see
            :func:`match_features`); False is the paper's plain top K.
        temperature: Soft nearest-neighbour positions in the fit
            (:func:`soft_matched_points`); 0 is the paper's hard matches.
        train_groups, train_group_size: ``G`` and ``K_g`` in training mode.
        test_groups, test_group_size: ``G`` and ``K_g`` in eval mode.
        test_consensus: Eval mode: > 0 selects the group by RANSAC-style consensus on
            all pairs with this inlier threshold (object units) and refits on the
            inliers (:func:`fit_groups`); 0 is the paper's selection.
        test_refit_scale: The scale of that refit: ``"symmetric"`` (Horn's ratio of
            spreads, which the inliers' noise does not shrink) or ``"least_squares"``
            (Umeyama's, which it does: the network's boxes came out at a median 0.77
            of the true volume).
        seed: Seed of the group sampling when no generator is passed.
    """

    backbone: PointNet2Config = field(default_factory=PointNet2Config)
    feature_dim: int = 128
    mesh_points: int = 1024
    observed_points: int = 1024
    heads: int = 4
    proj_len: int = 64
    k: int = 400
    bidirectional: bool = True
    one_to_one: bool = True
    temperature: float = 0.05
    train_groups: int = 10
    train_group_size: int = 40
    test_groups: int = 100
    test_group_size: int = 4
    test_consensus: float = 0.0
    test_refit_scale: str = "symmetric"
    seed: int = 0


class RegistrationNet(nn.Module):
    """Estimates the similarity taking deformed-mesh points onto the observed points.

    Args:
        config: Architecture and correspondence settings.
    """

    def __init__(self, config: RegistrationConfig | None = None):
        super().__init__()
        self.config = config = config or RegistrationConfig()
        if config.test_refit_scale not in REFIT_SCALES:
            raise ConfigError(
                f"register.model.test_refit_scale must be one of {', '.join(REFIT_SCALES)}, "
                f"got {config.test_refit_scale!r}"
            )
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
        # centre each cloud's features over its points before normalising: without it a
        # component common to all points dominates and every cosine distance starts in a
        # narrow band (0.1-0.25 measured at init), so ratio weights and soft matches are flat
        fm, fo = self.project(fm), self.project(fo)
        fm = fm - fm.mean(dim=1, keepdim=True)
        fo = fo - fo.mean(dim=1, keepdim=True)
        return F.normalize(fm, dim=-1), F.normalize(fo, dim=-1)

    def forward(
        self,
        mesh_points: torch.Tensor,
        observed_points: torch.Tensor,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
        features_only: bool = False,
    ) -> RegistrationResult | RegistrationFeatures:
        """Register.

        Args:
            mesh_points: ``(B, M, 3)`` points sampled from the deformed mesh (object frame).
            observed_points: ``(B, N, 3)`` observed points (camera frame, metres).
            generator: Random source of the groups (default: seeded by ``config.seed``,
                so outputs are deterministic).
            features_only: Stop after the features (a loss on them alone needs no pose;
                through ``forward``, so DDP sees the pass).

        Returns:
            :class:`RegistrationResult`, or :class:`RegistrationFeatures` with
            ``features_only``.
        """
        fm, fo = self.features(mesh_points, observed_points)
        if features_only:
            return RegistrationFeatures(fm, fo)
        if generator is None:
            generator = torch.Generator().manual_seed(self.config.seed)
        c = self.config
        groups, size = (
            (c.train_groups, c.train_group_size)
            if self.training
            else (c.test_groups, c.test_group_size)
        )
        return register_from_features(
            mesh_points,
            observed_points,
            fm,
            fo,
            c.k,
            groups,
            size,
            generator,
            c.bidirectional,
            c.one_to_one,
            c.temperature,
            0.0 if self.training else c.test_consensus,
            c.test_refit_scale == "symmetric",
        )
