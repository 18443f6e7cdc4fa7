"""Self-training through the renderer: render-verified pseudo-poses on the real crops.

After the template-view epochs, RegistrationNet estimates the pose of every *training*
crop (unlabeled) the way inference does — register, refine (ICP by default), render the
posed deformed template in the crop and score how well its visible surface and the
observation agree (:func:`catpose.refine.consistency`). Poses whose score reaches
``threshold`` become pseudo-labels: each observed point's place on the template is
``pose⁻¹ · point``, and the same contrastive correspondence loss that trains on template
views (:func:`catpose.losses.correspondence_contrastive_loss`) now trains on the real
crops, with their real sensor noise, occlusions and shapes. Each round relabels with the
model the previous round left.

The renderer carries this: it decides which pseudo-poses are kept. Measured on the
demo's training crops (b3517d2, threshold 0.7): 111 of 338 kept, 84.7 % of them within
10°5cm against 46.7 % of all.

Nothing here reads a pose label: the crops come from the training view
(``ground_truth=False``) and the score is computed from the observation alone.
Pseudo-labels are cached in ``RUN/register/pseudo_round<r>.pt`` so a resumed run uses the
very ones it trained on.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import torch

from catpose.errors import CatposeError, ConfigError
from catpose.io.atomic import atomic_write_bytes

__all__ = [
    "SelfTrainingConfig",
    "PseudoPoses",
    "pseudo_label",
    "save_pseudo_poses",
    "load_pseudo_poses",
    "pseudo_places",
    "round_of_epoch",
]

PSEUDO_REFINEMENTS = ("none", "icp", "rc", "select")


@dataclass
class SelfTrainingConfig:
    """Rounds of self-training after the ``register.optim.epochs`` template-view epochs.

    Attributes:
        rounds: Rounds of relabel-then-train (0: off, the template views alone).
        epochs: Epochs of each round (one epoch: every training crop once).
        threshold: Least consistency score (in ``[0, 1]``) a pseudo-pose needs to be used.
        weight: Weight of the contrastive loss on the pseudo-labelled real crops (the
            template-view term keeps ``template_views.weight``).
        lr: Learning rate during the rounds (constant; the schedule of the warm-up
            epochs does not continue).
        refine: Refinement of the pseudo-poses (``none``, ``icp``, ``rc`` or ``select``).
        support: Keep the refined pseudo-poses upright on each frame's supporting plane
            (found in the depth outside the instance masks, no label;
            :mod:`catpose.refine.support`), as inference does by default.
    """

    rounds: int = 0
    epochs: int = 5
    threshold: float = 0.7
    weight: float = 1.0
    lr: float = 3e-4
    refine: str = "icp"
    support: bool = False

    def validate(self, where: str = "register.self_training") -> None:
        """Raise :class:`~catpose.errors.ConfigError` on an inconsistent value."""
        if self.rounds < 0:
            raise ConfigError(f"{where}.rounds must be at least 0, got {self.rounds}")
        if self.rounds and self.epochs < 1:
            raise ConfigError(f"{where}.epochs must be at least 1, got {self.epochs}")
        if not 0.0 <= self.threshold <= 1.0:
            raise ConfigError(f"{where}.threshold must be in [0, 1], got {self.threshold}")
        if self.weight < 0:
            raise ConfigError(f"{where}.weight must be at least 0, got {self.weight}")
        if not self.lr > 0:
            raise ConfigError(f"{where}.lr must be positive, got {self.lr}")
        if self.refine not in PSEUDO_REFINEMENTS:
            raise ConfigError(
                f"{where}.refine must be one of {', '.join(PSEUDO_REFINEMENTS)}, "
                f"got {self.refine!r}"
            )


class PseudoPoses(NamedTuple):
    """Pseudo-poses of the training crops, indexed like the training view.

    Attributes:
        matrices: ``(K, 4, 4)`` float64 object-to-camera similarity of each crop (identity
            where ``estimated`` is False).
        scores: ``(K,)`` consistency score in ``[0, 1]`` (0 where not estimated).
        estimated: ``(K,)`` bool, False where estimation failed (degenerate input).
    """

    matrices: torch.Tensor
    scores: torch.Tensor
    estimated: torch.Tensor

    def kept(self, threshold: float) -> torch.Tensor:
        """``(K,)`` bool: crops whose pseudo-pose reaches ``threshold``."""
        return self.estimated & (self.scores >= threshold)


def round_of_epoch(epoch: int, warmup_epochs: int, config: SelfTrainingConfig) -> int | None:
    """The self-training round an epoch belongs to (None: a template-view epoch)."""
    if epoch < warmup_epochs or config.rounds == 0:
        return None
    r = (epoch - warmup_epochs) // config.epochs
    return r if r < config.rounds else None


def pseudo_label(
    estimator,
    dataset,
    progress: bool = True,
    description: str = "pseudo-poses",
) -> PseudoPoses:
    """Estimate (and score) the pose of every crop of ``dataset``.

    Args:
        estimator: A :class:`~catpose.pipeline.PoseEstimator` (its refinement is used).
        dataset: The training view; its items' ``points`` ``(N, 3)``, ``intrinsics``,
            ``category`` and (when present) ``up`` and ``pixels`` are read, nothing else.
        progress: Show a tqdm bar.
        description: The bar's label.

    Returns:
        :class:`PseudoPoses` with one row per item.
    """
    from tqdm import tqdm

    count = len(dataset)
    matrices = torch.eye(4, dtype=torch.float64).repeat(count, 1, 1)
    scores = torch.zeros(count, dtype=torch.float64)
    estimated = torch.zeros(count, dtype=torch.bool)
    for index in tqdm(range(count), desc=description, disable=not progress, dynamic_ncols=True):
        item = dataset[index]
        try:
            result = estimator.estimate_points(
                item["points"].double(),
                item["intrinsics"],
                item["category"],
                seed=index,
                up=item.get("up"),
                pixels=item.get("pixels"),
            )
        except CatposeError:  # too few points, no well-posed group: not labelled
            continue
        matrices[index] = result.similarity.matrix().double()
        scores[index] = float(result.score)
        estimated[index] = True
    return PseudoPoses(matrices, scores, estimated)


def save_pseudo_poses(path: str | Path, poses: PseudoPoses) -> None:
    """Write ``poses`` to ``path`` atomically."""
    buffer = io.BytesIO()
    torch.save(poses._asdict(), buffer)
    atomic_write_bytes(Path(path), buffer.getvalue())


def load_pseudo_poses(path: str | Path, count: int) -> PseudoPoses:
    """Read pseudo-poses written by :func:`save_pseudo_poses` for ``count`` crops.

    Raises:
        ConfigError: The file holds another number of crops (the data changed).
    """
    data = torch.load(Path(path), weights_only=True)
    poses = PseudoPoses(data["matrices"], data["scores"], data["estimated"])
    if poses.scores.shape[0] != count:
        raise ConfigError(
            f"{path}: pseudo-poses of {poses.scores.shape[0]} crops, but the training data "
            f"has {count}; delete the file (or train into a new run folder)"
        )
    return poses


def pseudo_places(matrices: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Object-frame places of observed points under their pseudo-poses.

    Args:
        matrices: ``(B, 4, 4)`` object-to-camera similarities (``s R | t``).
        points: ``(B, N, 3)`` camera-frame points.

    Returns:
        ``(B, N, 3)`` points ``(s R)⁻¹ (p - t)``, in ``points``' dtype.
    """
    linear = matrices[:, :3, :3].to(torch.float64)
    offset = matrices[:, :3, 3].to(torch.float64)
    local = torch.linalg.solve(linear, (points.to(torch.float64) - offset[:, None]).transpose(1, 2))
    return local.transpose(1, 2).to(points.dtype)
