"""The tests' true shapes: a family's mean shape with one parameter changed, built by the
family's own construction (not by the template's movable part), and placed in the
template's normalised frame.

Importable because ``pyproject.toml`` puts ``tests/support`` on pytest's path.
"""

from __future__ import annotations

import dataclasses

import torch

__all__ = ["mean_shape_with"]


def mean_shape_with(category: str, parameter: str, value: float):
    """The mean of ``category``'s family with ``parameter`` set to ``value``.

    Returns:
        ``(instance, in_template_frame)``: the instance's mesh in its own NOCS frame (a
        :class:`catpose.geometry.TriangleMesh`) and its ``(V, 3)`` float64 vertices where
        the template's pose puts the family's coordinates (the two bounding boxes, and so
        the two NOCS frames, may differ).
    """
    from catpose.shapes import _normalised as normalised_instance
    from catpose.shapes.families import FAMILIES

    mean = FAMILIES[category].mean()
    moved = dataclasses.replace(mean, **{parameter: value})
    instance = normalised_instance(moved.build())[0]
    low, high = (torch.tensor(b) for b in mean.parts_bounds())
    family_low, family_high = (torch.tensor(b) for b in moved.parts_bounds())
    size = (family_high - family_low).norm() / (high - low).norm()
    shift = ((family_high + family_low) / 2 - (high + low) / 2) / (high - low).norm()
    return instance, instance.vertices.double() * size + shift
