"""Coarse object point clouds fused from several views (the paper's weak shape supervision).

For each instance of a dataset, up to ``views`` images are chosen by farthest rotation
sampling with the quaternion distance ``min(|q1 - q2|, |q1 + q2|)``; its masked depth
in each is back-projected and taken into the normalised object frame with the
ground-truth pose (used here and only here), fused, and cleaned by mean shift: points
outside the largest mode's cluster (mixed edge pixels, sensor outliers) are dropped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from catpose.errors import MissingFileError
from catpose.geometry import (
    Intrinsics,
    Similarity,
    backproject,
    farthest_point_sampling,
    matrix_to_quaternion,
    quaternion_distance,
)
from catpose.io.exr import read_depth_exr
from catpose.io.images import read_depth_png
from catpose.io.nocs import read_gt

__all__ = [
    "InstanceViews",
    "collect_instances",
    "choose_views",
    "fuse_instance",
    "mean_shift_inliers",
    "build_coarse_clouds",
]


@dataclass
class InstanceViews:
    """Where an instance appears: frame names, instance ids and object->camera sRT."""

    key: str
    category: str
    mesh: str
    frames: list[str]
    ids: list[int]
    poses: list[np.ndarray]


def collect_instances(data: Path) -> dict[str, InstanceViews]:
    """Every instance of a synthetic dataset (keyed by its mesh path) and its views."""
    frames = sorted(data.glob("*_gt.json"))
    if not frames:
        raise MissingFileError(data, "no *_gt.json frames (is this a catpose synth folder?)")
    found: dict[str, InstanceViews] = {}
    for path in frames:
        gt = read_gt(path)
        name = path.name[: -len("_gt.json")]
        for inst in gt["instances"]:
            key = Path(inst["mesh"]).stem
            entry = found.setdefault(
                key, InstanceViews(key, inst["category"], inst["mesh"], [], [], [])
            )
            entry.frames.append(name)
            entry.ids.append(int(inst["instance_id"]))
            entry.poses.append(np.asarray(inst["sRT"], dtype=np.float64))
    return found


def choose_views(poses: list[np.ndarray], count: int) -> list[int]:
    """Indices of up to ``count`` poses spread over rotations (farthest rotation sampling)."""
    if len(poses) <= count:
        return list(range(len(poses)))
    sim = Similarity.from_matrix(torch.tensor(np.stack(poses)))
    q = matrix_to_quaternion(sim.rotation)
    chosen = [0]
    nearest = quaternion_distance(q, q[0:1])
    for _ in range(count - 1):
        nxt = int(nearest.argmax())
        chosen.append(nxt)
        nearest = torch.minimum(nearest, quaternion_distance(q, q[nxt : nxt + 1]))
    return chosen


def _depth(data: Path, name: str) -> np.ndarray:
    exr = data / f"{name}_depth.exr"
    return read_depth_exr(exr) if exr.is_file() else read_depth_png(data / f"{name}_depth.png")


def fuse_instance(data: Path, instance: InstanceViews, views: list[int]) -> np.ndarray:
    """Object-frame points ``(M, 3)`` of the instance from the chosen views."""
    from PIL import Image

    clouds = []
    for i in views:
        name = instance.frames[i]
        gt = read_gt(data / f"{name}_gt.json")
        intr = Intrinsics(**gt["intrinsics"])
        depth = torch.from_numpy(_depth(data, name).astype(np.float64))
        mask = np.asarray(Image.open(data / f"{name}_mask.png")) == instance.ids[i]
        points = backproject(depth, intr, torch.from_numpy(mask))
        if points.shape[0] == 0:
            continue
        pose = Similarity.from_matrix(torch.tensor(instance.poses[i]))
        clouds.append(pose.inverse().apply(points).numpy())
    return np.concatenate(clouds) if clouds else np.zeros((0, 3))


def mean_shift_inliers(
    points: np.ndarray,
    bandwidth: float = 0.35,
    seeds: int = 128,
    iterations: int = 30,
    min_share: float = 0.1,
) -> np.ndarray:
    """Boolean mask of the points in well-populated mean-shift clusters.

    Flat-kernel mean shift from ``seeds`` farthest-point seeds; modes closer than a
    bandwidth merge; each point joins its nearest mode. A surface splits into a few
    large clusters; stray points (mixed edge pixels seen against the background, sensor
    outliers) end in small ones: clusters with fewer than ``min_share`` of the largest
    cluster's points are dropped.
    """
    if len(points) < 4:
        return np.ones(len(points), dtype=bool)
    tree = cKDTree(points)
    pts = torch.from_numpy(points)
    start = farthest_point_sampling(pts, min(seeds, len(points))).numpy()
    modes = points[start].copy()
    for _ in range(iterations):
        neighbours = tree.query_ball_point(modes, bandwidth)
        moved = np.array(
            [points[n].mean(0) if len(n) else m for n, m in zip(neighbours, modes, strict=True)]
        )
        if np.abs(moved - modes).max() < 1e-5 * bandwidth:
            modes = moved
            break
        modes = moved
    merged: list[np.ndarray] = []
    for mode in modes:
        if all(np.linalg.norm(mode - other) > bandwidth for other in merged):
            merged.append(mode)
    _, label = cKDTree(np.stack(merged)).query(points)
    counts = np.bincount(label, minlength=len(merged))
    return counts[label] >= min_share * counts.max()


def build_coarse_clouds(
    data: Path, views: int = 16, bandwidth: float = 0.35, progress: bool = True
) -> dict[str, dict]:
    """Fuse, clean and save a coarse cloud per instance as ``data/coarse/<key>.ply``.

    Returns:
        ``{key: {"category", "views", "points", "removed"}}`` (also saved as
        ``data/coarse/summary.json``).
    """
    import trimesh
    from tqdm import tqdm

    from catpose.io.atomic import atomic_path, atomic_write_text, ensure_directory

    out = ensure_directory(data / "coarse")
    summary = {}
    for key, instance in tqdm(
        sorted(collect_instances(data).items()), desc="coarse-pc", disable=not progress
    ):
        chosen = choose_views(instance.poses, views)
        points = fuse_instance(data, instance, chosen)
        keep = mean_shift_inliers(points, bandwidth)
        cloud = points[keep]
        with atomic_path(out / f"{key}.ply") as tmp:
            tmp.write_bytes(trimesh.PointCloud(cloud).export(file_type="ply"))
        summary[key] = {
            "category": instance.category,
            "mesh": instance.mesh,
            "views": len(chosen),
            "available_views": len(instance.frames),
            "points": int(keep.sum()),
            "removed": int((~keep).sum()),
        }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary
