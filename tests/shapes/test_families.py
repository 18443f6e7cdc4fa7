"""Shape families: valid meshes across many seeds and both splits, variety measured
independently (trimesh sampling, scipy KD-tree), the held-out split, handles of every shape."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from catpose.errors import InputError
from catpose.shapes import CATEGORIES, handle_region, make_instance
from catpose.shapes.families import FAMILIES
from catpose.shapes.shipped import template_path

SEEDS = range(12)


@pytest.mark.parametrize("category", CATEGORIES)
@pytest.mark.parametrize("split", ["train", "test"])
def test_instances_are_closed_outward_one_solid_in_the_nocs_frame(category, split):
    for seed in range(6):
        tm = make_instance(category, seed, split).mesh.to_trimesh()
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0, seed
        assert 1000 <= len(tm.faces) <= 5000, (seed, len(tm.faces))
        assert len(tm.split(only_watertight=False)) == 1, seed
        lo, hi = tm.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)
        assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-6)


def _chamfer_x1e3(a: trimesh.Trimesh, b: trimesh.Trimesh) -> float:
    """The report's convention: sum of the two mean squared nearest-neighbour distances."""
    pa, pb = a.sample(4096, seed=1), b.sample(4096, seed=2)
    return 1e3 * float(
        (cKDTree(pb).query(pa)[0] ** 2).mean() + (cKDTree(pa).query(pb)[0] ** 2).mean()
    )


def test_instances_differ_from_their_template_as_real_categories_do():
    """Template-to-instance Chamfer over 12 seeds: >= 1.5 x1e-3 per category and >= 3.0 on
    average (NOCS REAL275's templates: 4.24), so that deformation has something to learn."""
    table = {}
    for category in CATEGORIES:
        tpl = trimesh.load(template_path(category), force="mesh", process=False)
        table[category] = np.mean(
            [_chamfer_x1e3(tpl, make_instance(category, s).mesh.to_trimesh()) for s in SEEDS]
        )
    print(" ".join(f"{c} {v:.2f}" for c, v in table.items()))
    assert min(table.values()) >= 1.5, table
    assert np.mean(list(table.values())) >= 3.0, table


@pytest.mark.parametrize("category", CATEGORIES)
def test_the_test_split_is_a_held_out_quadrant_of_the_parameters(category):
    family = FAMILIES[category]
    first, second = family.split_parameters()
    ranges = family.ranges()

    def unit(params, name):
        lo, hi = ranges[name]
        return (getattr(params, name) - lo) / (hi - lo)

    for seed in SEEDS:
        test = make_instance(category, seed, "test").params
        train = make_instance(category, seed, "train").params
        assert unit(test, first) > 0.5 and unit(test, second) < 0.5
        assert not (unit(train, first) > 0.5 and unit(train, second) < 0.5)
        assert make_instance(category, seed, "test").params == test  # seeded
    # training still covers each parameter's whole range (only the combination is held out)
    train = [make_instance(category, s, "train").params for s in range(40)]
    for name in (first, second):
        values = [unit(p, name) for p in train]
        assert min(values) < 0.2 and max(values) > 0.8
    with pytest.raises(InputError, match="shape split"):
        make_instance(category, 0, "validation")


def test_the_handle_region_is_right_for_every_handle_shape():
    """Oracle: the distance of each vertex to the same mug built without its handle
    (trimesh's exact closest points). Vertices on that cup are cup, those clearly off it
    handle; the junction (a thin band in between) is left out."""
    shapes = {}
    for seed in range(80):  # round to square loops, thin to thick, high to low, small to large
        mug = make_instance("mug", seed)
        key = (mug.params.squareness > 4, mug.params.thickness > 0.043, mug.params.attach > 0.5)
        shapes.setdefault(key, mug)
    assert len(shapes) == 8
    for mug in shapes.values():
        cup = trimesh.Trimesh(*_family_mesh(mug.params.build(with_handle=False)), process=False)
        vertices = mug.mesh.vertices.double().numpy()
        family = vertices * mug.diagonal + np.asarray(mug.centre)
        _, distance, _ = trimesh.proximity.closest_point(cup, family)
        on_cup, on_handle = distance < 1e-6, distance > 0.02
        predicted = handle_region(mug, vertices)
        assert on_handle.sum() > 50 and on_cup.sum() > 200
        assert not predicted[on_cup].any(), mug.params
        assert predicted[on_handle].mean() > 0.99, mug.params
        assert (vertices[predicted, 0] > 0).all()  # the handle is on +x


def _family_mesh(mesh):
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)
