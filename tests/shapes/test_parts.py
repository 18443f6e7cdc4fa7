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
    "category, parameter, value, motion, closer",
    [
        ("laptop", "lid_angle_deg", 70.0, np.radians(70.0 - 110.0), 0.05),
        ("laptop", "lid_angle_deg", 128.0, np.radians(128.0 - 110.0), 0.05),
        ("laptop", "lid_angle_deg", 150.0, np.radians(150.0 - 110.0), 0.05),
        ("camera", "lens_length", 0.05, 0.05 / 0.5, 0.05),
        ("camera", "lens_length", 0.95, 0.95 / 0.5, 0.05),
        # the bottle's change is smaller: the template is nearer, the noise floor the same
        ("bottle", "body_height", 0.30, 0.30 - 0.49, 0.1),
        ("bottle", "body_height", 0.68, 0.68 - 0.49, 0.1),
    ],
)
def test_moving_the_templates_part_builds_the_familys_shape_at_that_parameter(
    category, parameter, value, motion, closer
):
    """The template with its part moved (and renormalised) is the family's shape built
    with that parameter (the rest at the mean) up to sampling noise: far closer to it than
    the template (``closer`` times its distance), and about as close as the template is
    to the mean built again."""
    part = template_part(category)
    tpl = template(category)
    moved = part.move(tpl.vertices.double(), motion).numpy()
    faces = tpl.faces.numpy()
    truth = _built(category, **{parameter: value})
    template_mesh = trimesh.Trimesh(tpl.vertices.double().numpy(), faces, process=False)
    moved_mesh = trimesh.Trimesh(_in_nocs(moved), faces, process=False)
    noise = _chamfer(template_mesh, _built(category))
    assert _chamfer(moved_mesh, truth) < closer * _chamfer(template_mesh, truth)
    assert _chamfer(moved_mesh, truth) < 2.0 * noise
    assert abs(part.parameter_value(motion) - value) < 1e-9


@pytest.mark.parametrize("category", ["laptop", "camera", "bottle", "bowl"])
def test_the_part_moves_differentiably_and_not_at_rest(category):
    """At rest the mesh is unchanged; the derivative in the motion matches central finite
    differences (float64 gradcheck); the vertices off the part never move (the bowl's
    taper moves all but those on its axis)."""
    part = template_part(category)
    vertices = template(category).vertices.double()
    torch.testing.assert_close(part.move(vertices, part.at_rest), vertices, rtol=0, atol=1e-15)
    value = torch.tensor(part.at_rest + 0.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: part.move(vertices, x), (value,))
    moved = part.move(vertices, part.at_rest + 0.3)
    assert torch.equal(moved[~part.mask], vertices[~part.mask])
    movable = part.mask & (vertices[:, [0, 2]].norm(dim=1) > 1e-6)
    assert float((moved[movable] - vertices[movable]).norm(dim=1).min()) > 0


@pytest.mark.parametrize("category, motion", [("camera", 1.8), ("camera", 0.3), ("laptop", 0.5)])
def test_a_part_that_keeps_the_box_is_the_moved_mesh_renormalised_into_the_unmoved_box(
    category, motion
):
    """With ``keep_box`` the moved mesh is the plain move scaled and shifted (by hand, in
    numpy) into the unmoved mesh's bounding-box centre and diagonal; gradcheck in the
    motion; at rest nothing moves. The mesh here is off-centre and not of unit diagonal
    (as DeformNet's deformation of the template may be)."""
    plain = template_part(category)
    boxed = dataclasses.replace(plain, keep_box=True)
    vertices = template(category).vertices.double() * 1.3 + torch.tensor([0.1, -0.2, 0.05])
    moved = plain.move(vertices, motion).numpy()
    low, high = vertices.numpy().min(0), vertices.numpy().max(0)
    expected = _in_nocs(moved) * np.linalg.norm(high - low) + (low + high) / 2
    got = boxed.move(vertices, motion).numpy()
    np.testing.assert_allclose(got, expected, atol=1e-12)
    assert np.linalg.norm(got.max(0) - got.min(0)) == pytest.approx(np.linalg.norm(high - low))
    torch.testing.assert_close(boxed.move(vertices, boxed.at_rest), vertices, rtol=0, atol=1e-12)
    value = torch.tensor(motion, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: boxed.move(vertices, x), (value,))


def test_a_stretch_scales_an_extensions_parameter_by_its_factors_along_the_part_and_x():
    """Hand-worked: the template camera's lens (0.5 body widths) extended 1.6x and the mesh
    then stretched by (1.1, 0.9, 1.2) has a lens of 0.5 * 1.6 * 1.2 / 1.1 body widths (the
    lens runs along z, the width along x); the laptop's lid angle ignores a stretch."""
    stretch = torch.tensor([1.1, 0.9, 1.2])
    camera = template_part("camera")
    assert camera.parameter_value(1.6) == pytest.approx(0.8)
    assert camera.parameter_value(1.6, stretch) == pytest.approx(0.5 * 1.6 * 1.2 / 1.1)
    laptop = template_part("laptop")
    assert laptop.parameter_value(0.2, stretch) == laptop.parameter_value(0.2)


def test_every_category_but_the_can_and_the_mug_has_a_movable_part():
    have = {c for c in CATEGORIES if template_part(c) is not None}
    assert have == {"laptop", "camera", "bottle", "bowl"}
    assert torch.equal(template_part(5).mask, template_part("laptop").mask)  # NOCS ids too


def test_a_part_refuses_a_mesh_of_another_topology():
    with pytest.raises(InputError, match=r"laptop part: vertices must be \(608, 3\)"):
        template_part("laptop").move(template("can").vertices.double(), 0.1)


def test_the_bottles_slide_keeps_the_base_and_the_top_and_maps_heights_piecewise_linearly():
    """Hand-worked: the mean bottle's shoulder spans heights 0.49-0.64 of the family's
    unit height and its neck ends at 0.975. Sliding by 0.1 moves a point at height ``y``
    up by ``0.1 y / 0.49`` below the shoulder, by 0.1 on it and by
    ``0.1 (0.975 - y) / 0.335`` on the neck, nothing elsewhere; x and z never move."""
    part = template_part("bottle")
    vertices = template("bottle").vertices.double()
    height = ((vertices[:, 1] - vertices[:, 1].min()) / part.unit).numpy()  # family units
    moved = part.move(vertices, 0.1)
    shift = ((moved[:, 1] - vertices[:, 1]) / part.unit).numpy()
    expected = np.where(
        height <= 0.49,
        0.1 * height / 0.49,
        np.where(height <= 0.64, 0.1, np.clip(0.1 * (0.975 - height) / 0.335, 0.0, None)),
    )
    np.testing.assert_allclose(shift, expected, atol=1e-6)
    torch.testing.assert_close(moved[:, [0, 2]], vertices[:, [0, 2]], rtol=0, atol=0)
    assert part.parameter_value(0.1) == pytest.approx(0.59)
    # the family's whole range (at its top the neck is still 0.145 long)
    assert part.low == pytest.approx(0.30 - 0.49)
    assert part.high == pytest.approx(0.68 - 0.49)


def test_the_bowls_taper_scales_the_distance_from_its_axis_linearly_in_the_height():
    """Hand-worked: the mean bowl is 0.57 of its family's units high (depth 0.55 on a
    foot of 0.02). A taper of 0.2 keeps every height and scales a point's distance from
    the axis (the bowl's axis is the NOCS y axis) by ``1 + 0.2 (h / 0.57 - 1/2)``, ``h``
    its height above the base: 0.9 at the base, 1 at mid-height, 1.1 at the rim. Its
    range spans the rim-to-base ratios of the family's base radii (0.22-0.65, mean
    0.435): ``(1 + v / 2) / (1 - v / 2)`` from 0.435 / 0.65 to 0.435 / 0.22; no family
    parameter follows it."""
    part = template_part("bowl")
    vertices = template("bowl").vertices.double()
    built = FAMILIES["bowl"].mean().build()  # the family's units per NOCS unit: its diagonal
    diagonal = float(np.linalg.norm(built.bounds[1] - built.bounds[0]))
    height = ((vertices[:, 1] - vertices[:, 1].min()) * diagonal).numpy()
    moved = part.move(vertices, 0.2)
    np.testing.assert_allclose(moved[:, 1].numpy(), vertices[:, 1].numpy(), atol=1e-12)
    radius = vertices[:, [0, 2]].norm(dim=1).numpy()
    far = radius > 1e-3
    factor = moved[:, [0, 2]].norm(dim=1).numpy()[far] / radius[far]
    np.testing.assert_allclose(factor, 1 + 0.2 * (height[far] / 0.57 - 0.5), atol=1e-6)
    # the direction from the axis is kept
    cosine = (moved[far][:, [0, 2]] * vertices[far][:, [0, 2]]).sum(1) / (
        moved[far][:, [0, 2]].norm(dim=1) * vertices[far][:, [0, 2]].norm(dim=1)
    )
    assert float(cosine.min()) > 1 - 1e-12
    ratio = lambda v: (1 + v / 2) / (1 - v / 2)  # noqa: E731
    assert ratio(part.low) == pytest.approx(0.435 / 0.65)
    assert ratio(part.high) == pytest.approx(0.435 / 0.22)
    assert part.motion.parameter is None and part.parameter_value(0.2) == pytest.approx(0.2)


@pytest.mark.parametrize("base_radius", [0.22, 0.65])
def test_a_taper_brings_the_template_near_a_bowl_of_another_base_radius(base_radius):
    """The family's bowls at the ends of its base-radius range (the rest at the mean):
    the best taper over a grid of its range moves the template (renormalised) to below
    half of its distance from them (measured 0.30 and 0.33)."""
    part = template_part("bowl")
    tpl = template("bowl")
    faces = tpl.faces.numpy()
    truth = _built("bowl", base_radius=base_radius)
    template_mesh = trimesh.Trimesh(tpl.vertices.double().numpy(), faces, process=False)
    best = min(
        _chamfer(
            trimesh.Trimesh(_in_nocs(part.move(tpl.vertices.double(), v).numpy()), faces), truth
        )
        for v in np.linspace(part.low, part.high, 13)
    )
    assert best < 0.5 * _chamfer(template_mesh, truth)
