"""3D graph convolution (3DGCN, Lin et al. 2020), in plain torch.

A 3DGCN layer never sees coordinates, only the unit directions from a point to its
neighbours, ``normalize(p_n - p_i)``, compared with learned *support directions* by a
ReLU'd cosine. Neighbourhoods (kNN) and those directions are unchanged when the cloud
is shifted or uniformly scaled, so every feature here is shift- and scale-invariant by
construction (not rotation-invariant). Pooling sub-samples points with a fixed seed,
which keeps the invariance (the choice does not depend on the coordinates).

Layers:

- :class:`SurfaceConv`: the first layer (no input features): per kernel,
  ``sum_s max_n ReLU(<d_n, k_s>)`` over its ``S`` support directions.
- :class:`GraphConv`: ``W_c f_i + sum_s max_n ReLU(<d_n, k_s>) * (W_s f_n)``.
- :class:`GraphMaxPool`: max over the neighbours, then keep ``1/rate`` of the points.
- :class:`GCN3DEncoder`: the part-segmentation layout (conv, conv, pool, conv, conv,
  pool, conv), returning every layer's features, the points they live on and the
  global max-pooled feature.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from catpose.cache import BoundedCache, content_key
from catpose.errors import InputError
from catpose.geometry import gather_points, knn

__all__ = [
    "neighbour_indices",
    "neighbour_directions",
    "SurfaceConv",
    "GraphConv",
    "GraphMaxPool",
    "GCN3DFeatures",
    "GCN3DEncoder",
    "upsample_nearest",
    "NEIGHBOUR_CACHE_ELEMENTS",
]

NEIGHBOUR_CACHE_ELEMENTS = 1 << 24
"""Most neighbour indices :func:`neighbour_indices` remembers (int32, 64 MB): training
encodes the same clouds (a crop's observed points, a template's vertices) every epoch."""


_NEIGHBOURS: BoundedCache[torch.Tensor] = BoundedCache(NEIGHBOUR_CACHE_ELEMENTS, torch.Tensor.numel)


def neighbour_indices(points: torch.Tensor, k: int) -> torch.Tensor:
    """The ``k`` nearest *other* points of every point.

    Args:
        points: ``(B, N, 3)``.
        k: Neighbours, ``1 <= k < N``.

    Returns:
        ``(B, N, k)`` indices (the point itself excluded).
    """
    n = points.shape[-2]
    if not 1 <= k < n:
        raise InputError(f"3DGCN needs 1 <= neighbours < points; got {k} neighbours of {n} points")
    detached = points.detach()
    if detached.device.type != "cpu":
        return _own_neighbours(detached, k)
    # On CPU every cloud is searched alone and remembered by its contents (the result
    # cannot depend on the batch it first came in, nor on whether it was remembered).
    rows = []
    for cloud in detached:
        key = (k, content_key(cloud))
        found = _NEIGHBOURS.get(key)
        if found is None:
            found = _own_neighbours(cloud[None], k)[0].to(torch.int32)
            _NEIGHBOURS.put(key, found)
        rows.append(found)
    return torch.stack(rows).long()


def _own_neighbours(points: torch.Tensor, k: int) -> torch.Tensor:
    """``(B, N, k)``: the ``k`` nearest points of each point but itself."""
    # the query point is its own nearest neighbour (distance 0); duplicates may tie with it,
    # which is harmless: their direction is the zero vector
    return knn(points, points, k + 1).indices[..., 1:]


def neighbour_directions(points: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """Unit vectors from each point to its neighbours (zero for coincident points).

    Args:
        points: ``(B, N, 3)``.
        neighbours: ``(B, N, k)`` indices.

    Returns:
        ``(B, N, k, 3)``.
    """
    offsets = gather_points(points, neighbours) - points[:, :, None, :]
    return F.normalize(offsets, dim=-1, eps=1e-12)


class _Supports(nn.Module):
    """``kernels * supports`` learned unit directions."""

    def __init__(self, kernels: int, supports: int):
        super().__init__()
        self.kernels, self.supports = kernels, supports
        bound = 1.0 / kernels**0.5
        self.directions = nn.Parameter(torch.empty(3, supports * kernels).uniform_(-bound, bound))

    def theta(self, directions: torch.Tensor) -> torch.Tensor:
        """``(B, N, k, 3)`` unit directions -> ``(B, N, k, S * kernels)`` ReLU'd cosines."""
        return F.relu(directions @ F.normalize(self.directions, dim=0))


class SurfaceConv(nn.Module):
    """First 3DGCN layer: responses of learned direction kernels, no input features.

    Args:
        kernels: Output channels.
        supports: Support directions per kernel.
    """

    def __init__(self, kernels: int, supports: int = 1):
        super().__init__()
        self.support = _Supports(kernels, supports)

    def forward(self, directions: torch.Tensor) -> torch.Tensor:
        """``(B, N, k, 3)`` neighbour directions -> ``(B, N, kernels)``."""
        theta = self.support.theta(directions).max(dim=2).values  # (B, N, S*K)
        b, n, _ = theta.shape
        return theta.reshape(b, n, self.support.supports, self.support.kernels).sum(dim=2)


class GraphConv(nn.Module):
    """3DGCN convolution: centre term plus direction-weighted max over neighbours.

    Args:
        in_channels: Input feature channels.
        out_channels: Output channels (kernels).
        supports: Support directions per kernel.
    """

    def __init__(self, in_channels: int, out_channels: int, supports: int = 1):
        super().__init__()
        self.out_channels, self.supports = out_channels, supports
        self.linear = nn.Linear(in_channels, (supports + 1) * out_channels)
        self.support = _Supports(out_channels, supports)

    def forward(
        self, features: torch.Tensor, neighbours: torch.Tensor, directions: torch.Tensor
    ) -> torch.Tensor:
        """Convolve.

        Args:
            features: ``(B, N, C_in)``.
            neighbours: ``(B, N, k)`` indices.
            directions: ``(B, N, k, 3)`` from :func:`neighbour_directions`.

        Returns:
            ``(B, N, C_out)``.
        """
        b, n, k = neighbours.shape
        out = self.linear(features)
        centre, support = out[..., : self.out_channels], out[..., self.out_channels :]
        theta = self.support.theta(directions)  # (B, N, k, S*C_out)
        gathered = gather_points(support, neighbours)  # (B, N, k, S*C_out)
        response = (theta * gathered).max(dim=2).values
        response = response.reshape(b, n, self.supports, self.out_channels).sum(dim=2)
        return centre + response


class GraphMaxPool(nn.Module):
    """Max over each point's neighbours, then keep every ``rate``-th point of a seeded
    random permutation.

    Args:
        rate: Sub-sampling rate (keeps ``N // rate`` points).
        neighbours: Neighbours the max runs over.
        seed: Seed of the (coordinate-independent) sub-sampling.
    """

    def __init__(self, rate: int = 4, neighbours: int = 4, seed: int = 0):
        super().__init__()
        self.rate, self.neighbours, self.seed = rate, neighbours, seed

    def forward(self, points: torch.Tensor, features: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Pool.

        Args:
            points: ``(B, N, 3)``.
            features: ``(B, N, C)``.

        Returns:
            ``(points (B, N', 3), features (B, N', C), kept (N',) indices)``.
        """
        n = points.shape[1]
        kept_count = max(n // self.rate, 1)
        neighbours = neighbour_indices(points, min(self.neighbours, n - 1))
        pooled = torch.maximum(features, gather_points(features, neighbours).max(dim=2).values)
        generator = torch.Generator().manual_seed(self.seed)
        kept = torch.randperm(n, generator=generator)[:kept_count].to(points.device)
        return points[:, kept], pooled[:, kept], kept


def upsample_nearest(
    features: torch.Tensor, coarse_points: torch.Tensor, fine_points: torch.Tensor
) -> torch.Tensor:
    """Give every fine point the features of its nearest coarse point.

    Args:
        features: ``(B, N', C)`` on ``coarse_points``.
        coarse_points: ``(B, N', 3)``.
        fine_points: ``(B, N, 3)``.

    Returns:
        ``(B, N, C)``.
    """
    nearest = knn(fine_points.detach(), coarse_points.detach(), 1).indices[..., 0]
    return gather_points(features, nearest)


@dataclass(frozen=True)
class GCN3DFeatures:
    """What :class:`GCN3DEncoder` returns.

    Attributes:
        layers: Per encoder layer ``l``, ``(B, N_l, C_l)`` features.
        points: Per layer, the ``(B, N_l, 3)`` points the features live on.
        global_feature: ``(B, C_last)`` max over the last layer's points.
    """

    layers: tuple[torch.Tensor, ...]
    points: tuple[torch.Tensor, ...]
    global_feature: torch.Tensor

    def upsampled(self) -> list[torch.Tensor]:
        """Every layer's features carried to the input points (nearest pooled point)."""
        fine = self.points[0]
        return [
            f if p.shape[1] == fine.shape[1] else upsample_nearest(f, p, fine)
            for f, p in zip(self.layers, self.points, strict=True)
        ]


class GCN3DEncoder(nn.Module):
    """3DGCN part-segmentation encoder: conv, conv, pool, conv, conv, pool, conv.

    Args:
        channels: Output channels of the five convolution layers.
        neighbours: kNN size of the convolutions.
        supports: Support directions per kernel.
        pool_rate: Sub-sampling rate of the two pooling layers.
        pool_neighbours: Neighbours of the pooling max.
        seed: Seed of the pooling sub-sampling (fixed: outputs are deterministic).
    """

    def __init__(
        self,
        channels: tuple[int, int, int, int, int] = (128, 128, 256, 256, 512),
        neighbours: int = 16,
        supports: int = 1,
        pool_rate: int = 4,
        pool_neighbours: int = 4,
        seed: int = 0,
    ):
        super().__init__()
        if len(channels) != 5:
            raise InputError(f"GCN3DEncoder takes 5 channel counts, got {len(channels)}")
        self.channels, self.neighbours = tuple(channels), neighbours
        c0, c1, c2, c3, c4 = channels
        self.conv0 = SurfaceConv(c0, supports)
        self.conv1 = GraphConv(c0, c1, supports)
        self.pool1 = GraphMaxPool(pool_rate, pool_neighbours, seed)
        self.conv2 = GraphConv(c1, c2, supports)
        self.conv3 = GraphConv(c2, c3, supports)
        self.pool2 = GraphMaxPool(pool_rate, pool_neighbours, seed + 1)
        self.conv4 = GraphConv(c3, c4, supports)

    def level_sizes(self, n: int) -> tuple[int, int, int, int, int]:
        """Points at each of the five layers for an ``n``-point input."""
        n1 = max(n // self.pool1.rate, 1)
        n2 = max(n1 // self.pool2.rate, 1)
        return (n, n, n1, n1, n2)

    def forward(self, points: torch.Tensor) -> GCN3DFeatures:
        """Encode ``(B, N, 3)`` points (``N`` > neighbours)."""
        if points.dim() != 3 or points.shape[-1] != 3:
            raise InputError(f"points must be (B, N, 3), got {tuple(points.shape)}")
        k = self.neighbours
        nbr = neighbour_indices(points, k)
        dirs = neighbour_directions(points, nbr)
        f0 = F.relu(self.conv0(dirs))
        f1 = F.relu(self.conv1(f0, nbr, dirs))
        p1, g1, _ = self.pool1(points, f1)
        nbr1 = neighbour_indices(p1, min(k, p1.shape[1] - 1))
        dirs1 = neighbour_directions(p1, nbr1)
        f2 = F.relu(self.conv2(g1, nbr1, dirs1))
        f3 = F.relu(self.conv3(f2, nbr1, dirs1))
        p2, g2, _ = self.pool2(p1, f3)
        nbr2 = neighbour_indices(p2, min(k, p2.shape[1] - 1))
        dirs2 = neighbour_directions(p2, nbr2)
        f4 = self.conv4(g2, nbr2, dirs2)
        return GCN3DFeatures(
            (f0, f1, f2, f3, f4), (points, points, p1, p1, p2), f4.max(dim=1).values
        )
