"""The templates' movable parts against the shape families' own boolean construction."""

import dataclasses

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from catpose.errors import InputError
from catpose.shapes import CATEGORIES, template
from catpose.shapes.families import FAMILIES
from catpose.shapes.parts import template_part


def _chamfer(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """Symmetric mean squared nearest-neighbour distance of area samples (scipy)."""
    pa = trimesh.sample.sample_surface(a, 6000, seed=0)[0]
    pb = trimesh.sample.sample_surface(b, 6000, seed=1)[0]
    return float((cKDTree(pb).query(pa)[0] ** 2).mean() + (cKDTree(pa).query(pb)[0] ** 2).mean())


def _in_nocs(vertices: np.ndarray) -> np.ndarray:
    """Bounding box centred at the origin, unit diagonal."""
    low, high = vertices.min(0), vertices.max(0)
    return (vertices - (low + high) / 2) / np.linalg.norm(high - low)


def _built(category: str, **params) -> trimesh.Trimesh:
    """The family's mean shape with ``params`` changed, built by its boolean unions."""
    mesh = dataclasses.replace(FAMILIES[category].mean(), **params).build()
    return trimesh.Trimesh(_in_nocs(np.asarray(mesh.vertices)), mesh.faces, process=False)


@pytest.mark.parametrize(
    "category, parameter, value, motion",
    [
        ("laptop", "lid_angle_deg", 70.0, np.radians(70.0 - 110.0)),
        ("laptop", "lid_angle_deg", 128.0, np.radians(128.0 - 110.0)),
        ("laptop", "lid_angle_deg", 150.0, np.radians(150.0 - 110.0)),
        ("camera", "lens_length", 0.05, 0.05 / 0.5),
        ("camera", "lens_length", 0.95, 0.95 / 0.5),
    ],
)
def test_moving_the_templates_part_builds_the_familys_shape_at_that_parameter(
    category, parameter, value, motion
):
    """The template with its part moved (and renormalised) is the family's shape built
    with that parameter (the rest at the mean) up to sampling noise: far closer to it than
    the template, and about as close as the template is to the mean built again."""
    part = template_part(category)
    tpl = template(category)
    moved = part.move(tpl.vertices.double(), motion).numpy()
    faces = tpl.faces.numpy()
    truth = _built(category, **{parameter: value})
    template_mesh = trimesh.Trimesh(tpl.vertices.double().numpy(), faces, process=False)
    moved_mesh = trimesh.Trimesh(_in_nocs(moved), faces, process=False)
    noise = _chamfer(template_mesh, _built(category))
    assert _chamfer(moved_mesh, truth) < 0.05 * _chamfer(template_mesh, truth)
    assert _chamfer(moved_mesh, truth) < 2.0 * noise
    assert abs(part.parameter_value(motion) - value) < 1e-9


@pytest.mark.parametrize("category", ["laptop", "camera"])
def test_the_part_moves_differentiably_and_not_at_rest(category):
    """At rest the mesh is unchanged; the derivative in the motion matches central finite
    differences (float64 gradcheck); the vertices off the part never move."""
    part = template_part(category)
    vertices = template(category).vertices.double()
    torch.testing.assert_close(part.move(vertices, part.at_rest), vertices, rtol=0, atol=1e-15)
    value = torch.tensor(part.at_rest + 0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: part.move(vertices, x), (value,))
    moved = part.move(vertices, part.at_rest + 0.3)
    assert torch.equal(moved[~part.mask], vertices[~part.mask])
    assert float((moved[part.mask] - vertices[part.mask]).norm(dim=1).min()) > 0


def test_only_the_laptop_and_the_camera_have_a_movable_part():
    assert {c for c in CATEGORIES if template_part(c) is not None} == {"laptop", "camera"}
    assert torch.equal(template_part(5).mask, template_part("laptop").mask)  # NOCS ids too


def test_a_part_refuses_a_mesh_of_another_topology():
    with pytest.raises(InputError, match=r"laptop part: vertices must be \(608, 3\)"):
        template_part("laptop").move(template("can").vertices.double(), 0.1)
