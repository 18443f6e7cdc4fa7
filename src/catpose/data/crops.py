"""Object crops as a torch Dataset: observed points, category, template, coarse cloud.

Ground truth travels in a separate :class:`GroundTruth` field. A dataset built for
training (``ground_truth=False``, the default) fills it with a guard that raises
:class:`catpose.errors.GroundTruthAccessError` when touched, so no pose label can
reach the self-supervised training path unnoticed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from catpose.errors import CatposeError, InputError, MissingFileError
from catpose.geometry import Intrinsics, backproject
from catpose.io.nocs import read_frame_depth, read_gt, read_nocs_mask
from catpose.shapes import template

__all__ = ["GroundTruth", "GroundTruthAccessError", "ObjectCropDataset"]


class GroundTruthAccessError(CatposeError, RuntimeError):
    """Ground truth was read from a dataset built without it (the training view)."""


@dataclass(frozen=True)
class GroundTruth:
    """An instance's labels: 4x4 object->camera sRT, metric size, handle visibility, mesh path."""

    sRT: torch.Tensor
    size: torch.Tensor
    handle_visible: bool
    mesh: str


class _Guard:
    """Stands in for :class:`GroundTruth` in a training view: any attribute access raises."""

    __slots__ = ()

    def __getattr__(self, name):
        raise GroundTruthAccessError(
            f"ground truth ({name}) was read from a dataset built with ground_truth=False; "
            f"the self-supervised training path must not use pose labels"
        )

    def __repr__(self) -> str:
        return "<ground truth withheld>"


class ObjectCropDataset(torch.utils.data.Dataset):
    """One item per (frame, instance) of a ``catpose synth`` folder.

    Args:
        root: The dataset folder.
        num_points: Observed points per item (sampled with replacement when fewer).
        min_pixels: Instances with fewer valid masked pixels in a frame are skipped
            (counted in ``skipped``).
        ground_truth: Whether items carry their labels (evaluation) or a guard (training).
        seed: Base seed of the point sampling (item ``i`` uses ``seed + i``).

    Items are dicts: ``points`` (N, 3) float32 camera frame, ``category``, ``class_id``,
    ``template_vertices`` / ``template_faces``, ``coarse`` ((M, 3) float32 object-frame
    coarse cloud, or None when ``coarse-pc`` has not run), ``intrinsics``, ``frame``,
    ``instance_id`` and ``ground_truth``.
    """

    def __init__(
        self,
        root: str | Path,
        num_points: int = 1024,
        min_pixels: int = 32,
        ground_truth: bool = False,
        seed: int = 0,
    ):
        self.root = Path(root)
        if not self.root.is_dir():
            raise MissingFileError(self.root)
        if num_points < 1 or min_pixels < 1:
            raise InputError("num_points and min_pixels must be at least 1")
        self.num_points, self.min_pixels = int(num_points), int(min_pixels)
        self.ground_truth, self.seed = bool(ground_truth), int(seed)
        self._items: list[tuple[str, dict, dict]] = []
        frames = sorted(self.root.glob("*_gt.json"))
        if not frames:
            raise MissingFileError(
                self.root, "no *_gt.json frames (is this a catpose synth folder?)"
            )
        self.skipped = 0
        for path in frames:
            gt = read_gt(path)
            name = path.name[: -len("_gt.json")]
            mask = read_nocs_mask(self.root / f"{name}_mask.png")
            valid = read_frame_depth(self.root, name) > 0
            for inst in gt["instances"]:
                if int(((mask == inst["instance_id"]) & valid).sum()) >= self.min_pixels:
                    self._items.append((name, gt["intrinsics"], inst))
                else:  # (almost) hidden in this view
                    self.skipped += 1

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> dict:
        name, intr_dict, inst = self._items[index]
        intrinsics = Intrinsics(**intr_dict)
        depth = torch.from_numpy(read_frame_depth(self.root, name))
        mask = torch.from_numpy(
            read_nocs_mask(self.root / f"{name}_mask.png") == inst["instance_id"]
        )
        points = backproject(depth, intrinsics, mask)
        if points.shape[0] < self.min_pixels:
            raise InputError(
                f"{name} instance {inst['instance_id']}: {points.shape[0]} valid pixels, fewer than "
                f"min_pixels={self.min_pixels}"
            )
        rng = np.random.default_rng(self.seed + index)
        choice = rng.choice(
            points.shape[0], self.num_points, replace=points.shape[0] < self.num_points
        )
        mesh = template(inst["category"])
        coarse_path = self.root / "coarse" / f"{Path(inst['mesh']).stem}.ply"
        coarse = None
        if coarse_path.is_file():
            import trimesh

            coarse = torch.as_tensor(
                np.asarray(trimesh.load(coarse_path).vertices), dtype=torch.float32
            )
        truth = (
            GroundTruth(
                torch.tensor(inst["sRT"], dtype=torch.float64),
                torch.tensor(inst["size"], dtype=torch.float64),
                bool(inst["handle_visible"]),
                inst["mesh"],
            )
            if self.ground_truth
            else _Guard()
        )
        return {
            "points": points[torch.from_numpy(choice)].float(),
            "category": inst["category"],
            "class_id": int(inst["class_id"]),
            "template_vertices": mesh.vertices,
            "template_faces": mesh.faces,
            "coarse": coarse,
            "intrinsics": intrinsics,
            "frame": name,
            "instance_id": int(inst["instance_id"]),
            "ground_truth": truth,
        }
