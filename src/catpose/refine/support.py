"""The supporting plane as an up-direction prior.

Objects of the NOCS categories stand upright on a table: their +y axis is the table's
normal. The table fills most of a tabletop depth image around the objects, so its plane
is found by RANSAC on the pixels outside the instance masks (:func:`support_plane`); the
refinement then starts from the network's pose turned upright (:func:`upright`) and keeps
it upright, rotating only about the normal (:func:`catpose.refine.refine_with_icp` with
``axis``). Measured on 30 demo-spec development scenes (221 instances, the demo model's
``ours+select`` poses, the true up axis standing in for the plane): turning the poses
upright alone lifts the share within 5 deg / 5 cm from 65 to 93 % for bottles, 66 to 91 %
for bowls, 30 to 57 % for cameras and 4 to 29 % for laptops (a laptop's lid and base are
alike slabs: the network often swaps them).
"""

from __future__ import annotations

import torch

from catpose.errors import DegenerateInputError, InputError
from catpose.geometry import Intrinsics, Similarity, axis_angle_to_matrix, backproject
from catpose.geometry.plane import Plane, fit_plane

__all__ = ["SUPPORT_THRESHOLD", "support_plane", "upright"]

SUPPORT_THRESHOLD = 0.01
"""Inlier distance of the plane fit in metres (structured-light noise at 1.5 m is a few
millimetres; 1 cm keeps the table and not the objects' lower walls)."""


def support_plane(
    depth: torch.Tensor,
    exclude: torch.Tensor,
    intrinsics: Intrinsics,
    threshold: float = SUPPORT_THRESHOLD,
    max_points: int = 4000,
    min_share: float = 0.3,
    seed: int = 0,
) -> Plane | None:
    """The dominant plane of the depth image outside ``exclude``, normal towards the camera.

    Args:
        depth: ``(H, W)`` z-depth in metres (0 = no data).
        exclude: ``(H, W)`` bool, pixels not to use (the objects).
        intrinsics: The camera.
        threshold: Inlier distance in metres.
        max_points: Points sampled for the fit.
        min_share: Least share of the sampled points on the plane for it to count.
        seed: Seed of the sampling and of RANSAC.

    Returns:
        The plane in the camera frame, or None when fewer than 100 pixels are usable or
        fewer than ``min_share`` of them lie on one plane (no table in view).

    Raises:
        InputError: ``depth`` and ``exclude`` differ in shape.
    """
    if depth.shape != exclude.shape:
        raise InputError(
            f"depth {tuple(depth.shape)} and exclude {tuple(exclude.shape)} differ in shape"
        )
    points = backproject(depth.double(), intrinsics, ~exclude.bool())
    if points.shape[0] < 100:
        return None
    generator = torch.Generator().manual_seed(int(seed))
    if points.shape[0] > max_points:
        points = points[torch.randperm(points.shape[0], generator=generator)[:max_points]]
    try:
        fit = fit_plane(points, threshold, generator=generator)
    except DegenerateInputError:
        return None
    if float(fit.inliers.double().mean()) < min_share:
        return None
    return fit.plane


def upright(pose: Similarity, up: torch.Tensor) -> Similarity:
    """``pose`` turned by the smallest rotation about the object's origin that takes its
    +y axis to ``up`` (``(3,)``, camera frame): the object's centre stays where it was.

    Raises:
        InputError: ``up`` is not a non-zero 3-vector.
    """
    if not isinstance(up, torch.Tensor) or up.shape != (3,) or not bool(up.norm() > 0):
        raise InputError(f"up must be a non-zero (3,) tensor, got {up!r}")
    u = (up / up.norm()).to(pose.rotation.dtype)
    y = pose.rotation[:, 1]
    axis = torch.linalg.cross(y, u)
    sine, cosine = axis.norm(), torch.dot(y, u)
    if float(sine) < 1e-12:
        if float(cosine) > 0:
            return pose
        axis = pose.rotation[:, 0]  # upside down: half a turn about the object's x axis
    turn = axis_angle_to_matrix(axis / axis.norm() * torch.atan2(sine, cosine))
    return Similarity(pose.scale, turn @ pose.rotation, pose.translation)
