"""Category shapes: closed outward meshes in the NOCS frame (checked with trimesh and scipy)."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from catpose.errors import UnknownCategoryError
from catpose.shapes import CATEGORIES, category_info, make_instance, metric_scale, template

SYMMETRIC = [c for c in CATEGORIES if category_info(c).symmetric]


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("which", ["template", 0, 1, 2])
def test_meshes_are_closed_outward_and_in_the_nocs_frame(category, which):
    mesh = template(category) if which == "template" else make_instance(category, which).mesh
    tm = mesh.to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.volume > 0  # outward normals
    assert 1000 <= len(tm.faces) <= 5000
    lo, hi = tm.bounds
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)
    assert len(tm.split(only_watertight=False)) == 1  # one connected solid (unions are exact)


@pytest.mark.parametrize("category", SYMMETRIC)
def test_symmetric_categories_are_symmetric_about_y(category):
    vertices = template(category).vertices.double().numpy()
    angle = 2 * math.pi / 48 * 5  # a multiple of the revolution step
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    distance, _ = cKDTree(vertices).query(vertices @ rotation.T)
    assert distance.max() < 1e-5


def test_mug_handle_points_to_plus_x_and_laptop_lid_opens_up():
    # The bbox is centred, so the cup (most of the volume) sits on -x, the handle on +x.
    assert template("mug").to_trimesh().center_mass[0] < -0.03
    for seed in range(3):
        laptop = make_instance("laptop", seed)
        angle = laptop.params.lid_angle_deg
        assert 60 <= angle <= 130
        # The lid rises above the base: the y extent grows with the opening angle.
        extent = laptop.mesh.to_trimesh().extents
        assert extent[1] > 0.25 * extent[0]


def test_instances_are_seeded_and_vary():
    a, b, c = make_instance("bottle", 4), make_instance("bottle", 4), make_instance("bottle", 5)
    assert torch.equal(a.mesh.vertices, b.mesh.vertices) and a.params == b.params
    assert a.params != c.params
    assert template("bottle") is template("bottle")  # cached


def test_registry_and_metric_sizes():
    assert CATEGORIES == ("bottle", "bowl", "camera", "can", "laptop", "mug")
    assert [category_info(c).nocs_id for c in CATEGORIES] == [1, 2, 3, 4, 5, 6]
    assert category_info(6).name == "mug" and category_info("MUG").name == "mug"
    with pytest.raises(UnknownCategoryError, match="teapot"):
        category_info("teapot")
    with pytest.raises(UnknownCategoryError):
        make_instance("chair", 0)
    rng = np.random.default_rng(0)
    mesh = template("mug")
    height = float(mesh.vertices[:, 1].max() - mesh.vertices[:, 1].min())
    for _ in range(20):
        scale = metric_scale(mesh, "mug", rng)
        assert 0.08 <= scale * height <= 0.13


def test_handle_region_finds_the_handle_and_undoes_the_normalisation():
    from catpose.shapes import handle_region

    for seed in (0, 1):
        mug = make_instance("mug", seed)
        v = mug.mesh.vertices.double().numpy()
        handle = handle_region(mug, v)
        assert 0.05 < handle.mean() < 0.6  # the torus vertices
        assert (v[handle, 0] > v[~handle, 0].mean()).all()  # all on the +x side
        family = v * mug.diagonal + np.asarray(mug.centre)
        assert abs(family[:, 1].min()) < 1e-6  # the family's cup stands on y = 0
    assert not handle_region(make_instance("can", 0), np.zeros((4, 3))).any()


@pytest.mark.parametrize("category", CATEGORIES)
def test_instances_of_a_category_differ_measurably(category):
    from catpose.geometry import chamfer_distance, sample_surface

    gen = torch.Generator().manual_seed(0)
    a = make_instance(category, 10).mesh
    b = make_instance(category, 11).mesh
    pa = sample_surface(a.vertices.double(), a.faces, 8000, gen)
    pb = sample_surface(b.vertices.double(), b.faces, 8000, gen)
    pa2 = sample_surface(a.vertices.double(), a.faces, 8000, gen)
    between = float(chamfer_distance(pa, pb))
    within = float(chamfer_distance(pa, pa2))  # sampling noise of the same shape
    assert between > 3 * within


@pytest.mark.parametrize("category", CATEGORIES)
def test_shipped_template_files_match_the_code(category):
    from pathlib import Path

    from catpose.geometry import load_mesh

    shipped = load_mesh(
        Path(__file__).resolve().parents[2] / "scenes" / "templates" / f"{category}.obj"
    )
    current = template(category)
    assert torch.equal(shipped.faces, current.faces)
    assert (shipped.vertices - current.vertices).abs().max() < 1e-6  # regenerate them if this fails
