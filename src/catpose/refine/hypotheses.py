"""Render-verified hypothesis selection (``refine="select"``, ``ours+select``).

A mug seen from the side has its handle left or right, a camera its lens towards or away
from the viewer: the network's registration confuses such poses with their turns about
the object's up axis, and ICP keeps whichever side it starts on. Selection starts ICP from
the network's pose and from its turns by :data:`TURNS` about the object's +y axis, renders
each refined pose, and keeps the one whose visible points are most consistent with the
observation (:func:`catpose.refine.consistency`, also the instance's score).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch

from catpose.geometry import Similarity, axis_angle_to_matrix
from catpose.refine.consistency import consistency

__all__ = ["TURNS", "UPRIGHT_TURNS", "Selection", "select_hypothesis", "turned"]

TURNS: dict[str, tuple[float, ...]] = {"camera": (90.0, 180.0, 270.0)}
"""Turns (degrees about the object's +y) tried besides the network's pose, per category.
Symmetric categories need none. Mugs get none: their four turned candidates scored within
0.01-0.03 of each other (the handle is a few per cent of the points); their handle is read
off the observation instead (:func:`catpose.refine.find_handle`). Laptops get none: a
laptop turned by 180 deg (hinge on the other side, lid over the base's front) scores as
well as the right pose, so selection picked the wrong one more often than ICP alone kept
the right one."""

UPRIGHT_TURNS: dict[str, tuple[float, ...]] = {"camera": (90.0, 180.0, 270.0), "laptop": (180.0,)}
""":data:`TURNS` when the pose is kept upright on the supporting plane
(:mod:`catpose.refine.support`). Upright, a laptop turned by 180 deg has its lid on the
other side of the base, and the score tells the two apart: on 30 demo-spec development
scenes (48 laptops) laptops at 10 deg / 5 cm went 35.7 -> 52.4 % (mAP) with the half turn
and 45.8 % with all three turns, the other categories unchanged."""


class Selection(NamedTuple):
    """Attributes:
    similarity: The kept pose.
    visible: ``(R, 3)`` its rendered visible points (camera frame).
    score: Its consistency score.
    turn: The turn (degrees) it started from (0: the network's pose).
    scores: ``{turn: score}`` of every hypothesis.
    """

    similarity: Similarity
    visible: torch.Tensor
    score: float
    turn: float
    scores: dict[float, float]


def turned(pose: Similarity, degrees: float, centre: torch.Tensor | None = None) -> Similarity:
    """``pose`` turned by ``degrees`` about the object's +y axis through ``centre``
    (``(3,)`` normalised object frame; default its origin, the bounding-box centre):
    object point ``p`` goes where ``R_y(degrees) (p - c) + c`` went."""
    dtype = pose.rotation.dtype
    turn = axis_angle_to_matrix(torch.tensor([0.0, math.radians(degrees), 0.0], dtype=dtype))
    translation = pose.translation
    if centre is not None:
        centre = centre.to(dtype)
        translation = translation + pose.scale * (pose.rotation @ (centre - turn @ centre))
    return Similarity(pose.scale, pose.rotation @ turn, translation)


def select_hypothesis(
    pose: Similarity,
    observed: torch.Tensor,
    refine: Callable[[Similarity], tuple[Similarity, torch.Tensor]],
    turns: tuple[float, ...] = (),
    align: Callable[[Similarity], tuple[float, Similarity] | None] | None = None,
) -> Selection:
    """Refine ``pose`` and its ``turns`` and keep the most render-consistent.

    Args:
        pose: The network's object-to-camera pose.
        observed: ``(N, 3)`` camera-frame observed points.
        refine: Maps a starting pose to ``(refined pose, its rendered visible points)``
            (e.g. ICP on the visible points, :class:`catpose.pipeline.PoseEstimator`).
        turns: Degrees about the object's +y axis tried besides ``pose``.
        align: Given the kept refined pose, ``(turn in degrees, a new start)`` or None
            (e.g. :func:`catpose.refine.find_handle`'s turn). The start's refinement
            then replaces the kept pose whatever its score: ``align`` exists for what
            the score cannot tell apart.

    Returns:
        The :class:`Selection`; ties keep the earlier hypothesis (the network's first).
        An aligned pose's ``turn`` is the kept turn plus ``align``'s, modulo 360.
    """
    best, scores = None, {}
    for turn in (0.0, *turns):
        start = pose if turn == 0.0 else turned(pose, turn)
        refined, visible = refine(start)
        score = consistency(visible, observed, float(refined.scale)).score
        scores[turn] = score
        if best is None or score > best.score:
            best = Selection(refined, visible, score, turn, {})
    aligned = None if align is None else align(best.similarity)
    if aligned is not None:
        turn, start = aligned
        refined, visible = refine(start)
        turn = (best.turn + turn) % 360.0
        score = consistency(visible, observed, float(refined.scale)).score
        scores[turn] = score
        best = Selection(refined, visible, score, turn, {})
    return best._replace(scores=scores)
