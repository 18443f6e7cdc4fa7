"""Render-and-compare refinement moves a perturbed pose back toward the truth."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from family_shapes import mean_shape_with
from raycast_oracle import ray_cast_scene
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from catpose.eval.baselines import UPRIGHT
from catpose.eval.nocs_metrics import rotation_translation_error
from catpose.geometry import Intrinsics, Similarity, TriangleMesh
from catpose.refine import render_and_compare
from catpose.render.crops import ObjectCropRenderer, make_renderer
from catpose.render.lift import lift
from catpose.shapes import template

INTRINSICS = Intrinsics(150.0, 148.0, 63.3, 47.6, 128, 96)


def _case(mesh):
    """A true pose, the observation (rendered by an independent, interior-only, many-spp
    render) and a start 10 deg / 1.4 cm / 8 % in scale away from the truth."""
    truth = Similarity(torch.tensor(0.15, dtype=torch.float64), UPRIGHT @ torch.tensor(Rotation.from_euler("y", 30, degrees=True).as_matrix()),
                       torch.tensor([0.01, 0.02, 0.6], dtype=torch.float64))  # fmt: skip
    observed = _rendered_points(truth, mesh, seed=1)
    start = Similarity(truth.scale * 1.08, truth.rotation @ torch.tensor(Rotation.from_euler("xy", [6, -8], degrees=True).as_matrix()),
                       truth.translation + torch.tensor([0.008, -0.006, 0.01], dtype=torch.float64))  # fmt: skip
    return truth, observed, start


def _fixed_mesh(path):
    """A mesh file read by trimesh (not catpose's reader)."""
    mesh = trimesh.load(path, process=False, force="mesh")
    return TriangleMesh(torch.tensor(mesh.vertices), torch.tensor(mesh.faces, dtype=torch.long))


def _rendered_points(pose, mesh, seed):
    reference = make_renderer("mitsuba-interior", INTRINSICS, spp=16)
    out = reference.render(pose.apply(mesh.vertices.double()), mesh.faces, seed=seed)
    return lift(out.depth, out.mask, INTRINSICS).double()


def _crops(renderer):
    return ObjectCropRenderer(
        INTRINSICS,
        lambda k: (
            make_renderer(renderer, k, spp=2)
            if renderer == "mitsuba"
            else make_renderer(renderer, k)
        ),
        window=48,
    )


def _independent_chamfer(a, b):
    """Symmetric mean squared nearest-neighbour distance by scipy's KD-tree (the oracle)."""
    a, b = a.numpy(), b.numpy()
    return float((cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean())


@pytest.mark.parametrize("category", ["camera", "mug", "laptop"])
def test_refinement_never_returns_a_pose_less_consistent_than_its_start(category):
    """What the method guarantees whatever the mesh: it keeps the most consistent pose it
    evaluated, so the refined pose explains the observation no worse than the start did,
    measured here by an independent render and an independent Chamfer. (Its losses are
    2-spp estimates with a new seed per step, hence the 2 % margin. On the mug it barely
    improves: render-and-compare from a 10 deg start is weak on thin handles.)"""
    mesh = template(category)
    truth, observed, start = _case(mesh)
    result = render_and_compare(start, mesh, observed, _crops("mitsuba"), iterations=40)
    assert np.isfinite(result.losses).all() and min(result.losses) <= result.losses[0]
    before = _independent_chamfer(_rendered_points(start, mesh, seed=5), observed)
    after = _independent_chamfer(_rendered_points(result.similarity, mesh, seed=5), observed)
    assert after <= 1.02 * before, (before, after)


@pytest.mark.parametrize("renderer", ["mitsuba"])
def test_refinement_reduces_the_pose_error(renderer):
    """On a compact camera (the shape family's mean before the families widened, kept
    here as a fixed file) the Chamfer basin holds the truth: every part of the pose ends
    closer than it started (translation by a clear margin). Not on every shape: on a box
    of sides 0.8/0.5/0.33 translation and rotation improve but scale drifts 8 -> 11 %,
    and on today's camera template the start is kept."""
    mesh = _fixed_mesh(Path(__file__).parent / "data" / "compact_camera.obj")
    truth, observed, start = _case(mesh)
    result = render_and_compare(start, mesh, observed, _crops(renderer), iterations=40)
    before = rotation_translation_error(start.matrix().numpy(), truth.matrix().numpy(), "camera")
    after = rotation_translation_error(
        result.similarity.matrix().numpy(), truth.matrix().numpy(), "camera"
    )
    assert after[1] < 0.6 * before[1], (before, after)  # translation (cm)
    assert after[0] < before[0], (before, after)  # rotation (degrees)
    scale_error = abs(float(result.similarity.scale / truth.scale) - 1)
    assert scale_error < abs(float(start.scale / truth.scale) - 1), scale_error


def test_refinement_about_an_axis_keeps_the_pose_upright_and_turns_it_back():
    """Given the up axis, the rotation is corrected only by a turn about it: from the
    truth turned 20 deg about the true up (scale 8 % and 1.2 cm off) the object's +y stays
    on that axis to rounding, the turn comes back toward the truth (scipy's rotation
    distance) and the pose explains the observation no worse than the start did (an
    independent render and Chamfer). Only part of the turn comes back (to about 17 deg):
    the Chamfer of the rendered points is flat in yaw on this compact camera."""
    mesh = _fixed_mesh(Path(__file__).parent / "data" / "compact_camera.obj")
    truth, observed, _ = _case(mesh)
    up = truth.rotation[:, 1]
    turn = torch.tensor(Rotation.from_rotvec(np.radians(20) * up.numpy()).as_matrix())
    start = Similarity(truth.scale * 1.08, turn @ truth.rotation,
                       truth.translation + torch.tensor([0.008, 0.0, -0.009], dtype=torch.float64))  # fmt: skip
    result = render_and_compare(start, mesh, observed, _crops("mitsuba"), iterations=40, axis=up)
    refined = result.similarity
    np.testing.assert_allclose(refined.rotation[:, 1].numpy(), up.numpy(), atol=1e-9)

    def degrees(pose):
        relative = Rotation.from_matrix((pose.rotation @ truth.rotation.T).numpy())
        return float(np.degrees(relative.magnitude()))

    assert degrees(refined) < degrees(start) - 1.0, (degrees(start), degrees(refined))
    before = _independent_chamfer(_rendered_points(start, mesh, seed=5), observed)
    after = _independent_chamfer(_rendered_points(refined, mesh, seed=5), observed)
    assert after <= 1.02 * before, (before, after)


@pytest.mark.parametrize("axis", [torch.zeros(3), torch.ones(2)])
def test_refinement_refuses_an_axis_that_is_not_a_direction(axis):
    from catpose.errors import InputError

    mesh = _fixed_mesh(Path(__file__).parent / "data" / "compact_camera.obj")
    truth, observed, start = _case(mesh)
    with pytest.raises(InputError, match="axis must be a non-zero"):
        render_and_compare(start, mesh, observed, _crops("mitsuba"), axis=axis)


def _ray_cast_scene(meshes, camera=INTRINSICS):
    """Depth and the id of the first-hit mesh per pixel (-1: none) by trimesh ray casting."""
    return ray_cast_scene(meshes, camera)


def _occluded_case(wall: bool = False):
    """The compact camera at the truth of :func:`_case`, a box in front hiding its left
    part (and with ``wall`` a wall behind both, so that the pixels around the object are
    known to show something else), observed by trimesh ray casting; a start turned 12 deg
    about the true up, 1.1 cm and 6 % in scale away."""
    mesh = _fixed_mesh(Path(__file__).parent / "data" / "compact_camera.obj")
    truth, _, _ = _case(mesh)
    box = trimesh.creation.box(extents=(0.05, 0.3, 0.02))
    box.apply_translation((float(truth.translation[0]) - 0.055, 0.0, 0.5))
    others = [box]
    if wall:
        others.append(trimesh.creation.box(extents=(3.0, 3.0, 0.01)))
        others[-1].apply_translation((0.0, 0.0, 0.9))
    depth, owner = _ray_cast_scene(
        [(truth.apply(mesh.vertices.double()), mesh.faces)]
        + [(torch.tensor(b.vertices), torch.tensor(b.faces)) for b in others]
    )
    mask = owner == 0
    assert 0 < int(mask.sum()) and int((owner == 1).sum()) > 100
    up = truth.rotation[:, 1]
    turn = torch.tensor(Rotation.from_rotvec(np.radians(12) * up.numpy()).as_matrix())
    start = Similarity(truth.scale * 1.06, turn @ truth.rotation,
                       truth.translation + torch.tensor([0.007, 0.0, 0.0085], dtype=torch.float64))  # fmt: skip
    return mesh, truth, start, depth, mask, up


def test_per_pixel_refinement_recovers_a_perturbation_behind_an_occluder():
    """The per-pixel objective (robust depth + silhouette, occluded pixels skipped) takes
    a start turned, shifted and scaled away back toward the truth although a box hides
    part of the object: rotation (scipy's distance), translation and scale all end at
    less than half their start error. The occluder matters: shown as far background
    instead (the same mask, nothing known to be in front), the silhouette's hidden part
    pulls the scale down (measured 2.2 % off instead of 0.07 %). The lifted-point Chamfer
    objective from the same start does not bring the turn back (measured 12 -> 13 deg)."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation

    mesh, truth, start, depth, mask, up = _occluded_case()
    observed = backproject(depth, INTRINSICS, mask)

    def errors(pixels):
        refined = render_and_compare(start, mesh, observed, _crops("mitsuba"), iterations=40,
                                     axis=up, pixels=pixels).similarity  # fmt: skip
        degrees, cm = rotation_translation_error(
            refined.matrix().numpy(), truth.matrix().numpy(), "camera"
        )
        return degrees, cm, abs(float(refined.scale / truth.scale) - 1)

    before = rotation_translation_error(start.matrix().numpy(), truth.matrix().numpy(), "camera")
    before = (*before, abs(float(start.scale / truth.scale) - 1))
    aware = errors(pixel_observation(depth, mask))
    assert all(a < 0.5 * b for a, b in zip(aware, before, strict=True)), (before, aware)
    background = torch.where(~mask & (depth > 0), torch.full_like(depth, 2.0), depth)
    unaware = errors(pixel_observation(background, mask))
    assert aware[2] < 0.5 * unaware[2], (aware, unaware)
    chamfer = errors(None)
    assert aware[0] < 0.5 * chamfer[0], (aware, chamfer)


def test_silhouette_overlap_is_the_iou_over_the_compared_pixels_by_hand():
    """4 x 4 window: rendered columns 0-1 (depth 1 m), observed instance columns 1-2. All
    known: IoU 4 / 12. Something observed 0.5 m in front over column 0 (not the
    instance): occluded, skipped, 4 / 8. Column 2 unknown instead: 4 / 8; half known:
    4 / 10. Nothing rendered or observed: 0."""
    from catpose.refine import WindowObservation, silhouette_overlap
    from catpose.render.base import RenderOutput, Window

    zeros = torch.zeros(4, 4, dtype=torch.float64)
    shown = zeros.clone()
    shown[:, :2] = 1.0
    render = RenderOutput(shown * 1.0, shown, shown, shown * 1.0, Window(0, 0, 4, 4))
    instance = zeros.clone()
    instance[:, 1:3] = 1.0
    known = torch.ones(4, 4, dtype=torch.float64)
    plain = WindowObservation(instance, instance * 1.0, zeros, known)
    assert silhouette_overlap(render, plain) == pytest.approx(4 / 12)
    front = zeros.clone()
    front[:, 0] = 0.5
    assert silhouette_overlap(render, plain._replace(front=front)) == pytest.approx(4 / 8)
    unknown = known.clone()
    unknown[:, 2] = 0.0
    assert silhouette_overlap(render, plain._replace(known=unknown)) == pytest.approx(4 / 8)
    unknown[:, 2] = 0.5
    assert silhouette_overlap(render, plain._replace(known=unknown)) == pytest.approx(4 / 10)
    empty = RenderOutput(zeros, zeros, zeros, zeros, Window(0, 0, 4, 4))
    assert silhouette_overlap(empty, plain._replace(instance=zeros)) == 0.0


def test_refinement_reports_how_well_its_start_and_its_result_overlap_the_mask():
    """The compact camera of :func:`_occluded_case` behind its box, with the wall: the
    refined pose's silhouette agrees better with the observed mask than the start's, the
    truth's agrees best; without images there is no overlap."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation

    mesh, truth, start, depth, mask, up = _occluded_case(wall=True)
    observed = backproject(depth, INTRINSICS, mask)
    pixels = pixel_observation(depth, mask)

    def refined(pose, iterations):  # (no early stop: this start's loss plateaus a while)
        return render_and_compare(pose, mesh, observed, _crops("mitsuba"), iterations=iterations,
                                  patience=iterations, axis=up, pixels=pixels)  # fmt: skip

    result, at_truth = refined(start, 40), refined(truth, 1)
    assert 0.0 < result.start_overlap < result.overlap <= 1.0, result
    assert result.overlap > 0.95 and at_truth.start_overlap > 0.95, (result, at_truth)
    assert at_truth.start_overlap > result.start_overlap
    lifted = render_and_compare(start, mesh, observed, _crops("mitsuba"), iterations=2)
    assert lifted.overlap is None and lifted.start_overlap is None


def _surface_chamfer(a: TriangleMesh, b: TriangleMesh) -> float:
    """Chamfer of two meshes' surfaces by trimesh's area sampling and scipy's KD-tree."""
    samples = []
    for mesh in (a, b):
        surface = trimesh.Trimesh(mesh.vertices.numpy(), mesh.faces.numpy(), process=False)
        samples.append(torch.tensor(trimesh.sample.sample_surface(surface, 4000, seed=3)[0]))
    return _independent_chamfer(*samples)


def _normalised(vertices: torch.Tensor) -> torch.Tensor:
    """Bounding box centred at the origin, unit diagonal (NumPy-free, by hand)."""
    low, high = vertices.amin(0), vertices.amax(0)
    return (vertices - (low + high) / 2) / (high - low).norm()


def _stretched_can():
    """The can template, its true pose (:func:`_case`), the true shape (the template 1.15x
    wider and 0.87x as tall, renormalised) and its trimesh ray-cast observation: the
    back-projected points and the pixel observation."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation

    mesh = template("can")
    truth, _, _ = _case(mesh)
    true_stretch = torch.tensor([1.15, 0.87, 1.15], dtype=torch.float64)
    stretched = TriangleMesh(_normalised(mesh.vertices.double() * true_stretch), mesh.faces)
    depth, owner = _ray_cast_scene([(truth.apply(stretched.vertices), mesh.faces)])
    mask = owner == 0
    observed = backproject(depth, INTRINSICS, mask)
    return mesh, truth, stretched, observed, pixel_observation(depth, mask)


def test_refinement_with_a_radial_stretch_recovers_the_objects_proportions():
    """A can 1.15x wider and 0.87x as tall as the template (its height-to-width ratio
    0.76 of the template's), observed by trimesh ray casting at a known upright pose;
    render-and-compare from the true pose of the *unstretched* template fits a radial
    stretch: the fitted ratio is within 6 % of the truth's (at a stretch step of 0.05; at
    the default 0.02, chosen on development scenes where the shapes differ less, this
    start ends on a plateau at 0.88 of the ratio in 40 steps), and the renormalised shape (:func:`stretched_shape`) is far closer to the
    true shape than the template is (Chamfer by trimesh sampling and scipy). Posing the
    renormalised shape by the returned pose puts it where the stretched pose put the
    template. Without a stretch (or a part) the result has none."""
    from catpose.geometry import Affine
    from catpose.refine import stretched_shape

    mesh, truth, stretched, observed, pixels = _stretched_can()
    up = truth.rotation[:, 1]
    result = render_and_compare(truth, mesh, observed, _crops("mitsuba"), iterations=80,
                                patience=10, axis=up, pixels=pixels,
                                stretch="radial", stretch_lr=0.05)  # fmt: skip
    k = result.stretch
    assert k is not None and float(k[0]) == float(k[2])
    ratio = float(k[1] / k[0]) / (0.87 / 1.15)
    assert abs(ratio - 1) < 0.06, (k, ratio)
    placed, shape = stretched_shape(result.similarity, mesh, k)
    np.testing.assert_allclose(
        placed.apply(shape.vertices.double()).numpy(),
        Affine.stretched(result.similarity, k).apply(mesh.vertices.double()).numpy(),
        atol=1e-7,
    )
    extent = shape.vertices.amax(0) - shape.vertices.amin(0)
    assert abs(float(extent.norm()) - 1) < 1e-6  # (the template is float32)
    assert float((shape.vertices.amax(0) + shape.vertices.amin(0)).abs().max()) < 1e-6
    before = _surface_chamfer(TriangleMesh(mesh.vertices.double(), mesh.faces), stretched)
    after = _surface_chamfer(shape, stretched)
    assert after < 0.2 * before, (before, after)
    rigid = render_and_compare(truth, mesh, observed, _crops("mitsuba"), iterations=2,
                               axis=up, pixels=pixels)  # fmt: skip
    assert rigid.stretch is None and rigid.part is None


@pytest.mark.parametrize(
    "category, parameter, value, tolerance",
    [("laptop", "lid_angle_deg", 128.0, 3.0), ("bottle", "body_height", 0.62, 0.02)],
)
def test_refinement_fits_the_templates_movable_part(category, parameter, value, tolerance):
    """A shape of the family's mean but with one part moved (a laptop's lid opened to 128
    deg, the template's: 110; a bottle's shoulder raised to a body height of 0.62, the
    template's: 0.49), built by the family's own construction and observed by trimesh
    ray casting at a known upright pose; render-and-compare from the true pose of the
    template fits the part's motion: the fitted parameter is within ``tolerance`` of the
    truth, the moved template (renormalised) is far closer to the true shape than the
    template (Chamfer by trimesh sampling and scipy, below 0.2 of the template's), and
    the pose stays within 2 deg / 5 mm (a bottle's: its axis within 2 deg)."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation
    from catpose.shapes.parts import template_part

    mesh, part = template(category), template_part(category)
    truth, _, _ = _case(mesh)
    instance, in_template_frame = mean_shape_with(category, parameter, value)
    depth, owner = _ray_cast_scene([(truth.apply(in_template_frame), instance.faces)])
    mask = owner == 0
    observed = backproject(depth, INTRINSICS, mask)
    up = truth.rotation[:, 1]
    result = render_and_compare(truth, mesh, observed, _crops("mitsuba"), iterations=80,
                                patience=10, axis=up, pixels=pixel_observation(depth, mask),
                                part=part)  # fmt: skip
    assert result.part is not None
    fitted = part.parameter_value(result.part)
    assert abs(fitted - value) < tolerance, fitted
    relative = (result.similarity.rotation.T @ truth.rotation).numpy()
    rotation_error = np.degrees(Rotation.from_matrix(relative).magnitude())
    if category == "bottle":  # symmetric about its +y: only that axis's direction counts
        cosine = float(result.similarity.rotation[:, 1] @ truth.rotation[:, 1])
        rotation_error = np.degrees(np.arccos(min(cosine, 1.0)))
    translation_error = float((result.similarity.translation - truth.translation).norm())
    assert rotation_error < 2.0 and translation_error < 0.005, (rotation_error, translation_error)
    moved = TriangleMesh(_normalised(part.move(mesh.vertices.double(), result.part)), mesh.faces)
    before = _surface_chamfer(TriangleMesh(mesh.vertices.double(), mesh.faces), instance)
    after = _surface_chamfer(moved, instance)
    assert after < 0.2 * before, (before, after)


@pytest.mark.parametrize("keep_box", [True, False])
def test_a_boxed_lens_is_fitted_from_the_instances_own_pose(keep_box):
    """A camera of the family's mean but with a lens of length 0.85 (the template's: 0.5),
    built by the family's own construction, normalised in its own bounding box (as every
    instance's NOCS frame is) and observed by trimesh ray casting at a known pose; render-
    and-compare from that pose of the template fits the lens. With the box kept
    (``keep_box``: a longer lens makes the body smaller, the whole object's box stays the
    pose's) the fitted lens length is within 0.1 of the truth, the pose's scale within 3 %
    and its centre within 3 mm of the truth, and the moved template (renormalised) at less
    than half the template's Chamfer distance to the true shape (trimesh sampling, scipy).
    Without it the longer lens enlarges the whole camera: here the fit still finds the
    lens, but only by shrinking the pose's scale below 0.95 and moving it by over 5 mm (on
    noisy scenes, with the stretch and an early stop, such fits stopped short)."""
    import dataclasses

    from catpose.geometry import backproject
    from catpose.refine import pixel_observation
    from catpose.shapes import _normalised as normalised_instance
    from catpose.shapes.families import FAMILIES
    from catpose.shapes.parts import template_part

    mesh = template("camera")
    part = dataclasses.replace(template_part("camera"), keep_box=keep_box)
    truth, _, _ = _case(mesh)
    truth = Similarity(truth.scale, truth.rotation @ torch.tensor(
        Rotation.from_euler("y", 30, degrees=True).as_matrix()), truth.translation)  # fmt: skip
    params = dataclasses.replace(FAMILIES["camera"].mean(), lens_length=0.85)
    instance = normalised_instance(params.build())[0]
    depth, owner = _ray_cast_scene([(truth.apply(instance.vertices.double()), instance.faces)])
    mask = owner == 0
    result = render_and_compare(truth, mesh, backproject(depth, INTRINSICS, mask),
                                _crops("mitsuba"), iterations=80, patience=10,
                                axis=truth.rotation[:, 1], pixels=pixel_observation(depth, mask),
                                part=part, part_lr=0.05)  # fmt: skip
    fitted = part.parameter_value(result.part)
    assert abs(fitted - 0.85) < 0.1, fitted
    scale = float(result.similarity.scale / truth.scale)
    shift = float((result.similarity.translation - truth.translation).norm())
    if not keep_box:  # the pose had to absorb the longer lens
        assert scale < 0.95 and shift > 0.005, (scale, shift)
        return
    assert abs(scale - 1) < 0.03 and shift < 0.003, (scale, shift)
    moved = TriangleMesh(_normalised(part.move(mesh.vertices.double(), result.part)), mesh.faces)
    before = _surface_chamfer(TriangleMesh(mesh.vertices.double(), mesh.faces), instance)
    assert _surface_chamfer(moved, instance) < 0.5 * before


@pytest.mark.parametrize(
    "options, message",
    [
        ({"stretch": "sideways"}, "stretch must be one of"),
        ({"part": "laptop"}, "laptop part: vertices must be"),
        ({"shape_prior": -1.0}, "shape_prior must be a weight >= 0"),
        ({"shape_prior": float("nan")}, "shape_prior must be a weight >= 0"),
        ({"part_start": 0.1}, "part_start 0.1 without a part"),
        ({"part": "laptop", "part_start": 2.0}, r"part_start 2.0 outside \[-0.6981, 0.6981\]"),
    ],  # fmt: skip
)
def test_refinement_refuses_an_unknown_stretch_or_a_part_of_another_topology(options, message):
    from catpose.errors import InputError
    from catpose.shapes.parts import template_part

    if "part" in options:
        options = {**options, "part": template_part(options["part"])}
    mesh = template("can")
    truth, observed, _ = _case(mesh)
    with pytest.raises(InputError, match=message):
        render_and_compare(truth, mesh, observed, _crops("mitsuba"), **options)


def test_a_shape_prior_keeps_the_stretch_at_rest():
    """The can of the radial-stretch test (1.15x wider, 0.87x as tall as the template) fitted
    from the true pose with a strong shape prior: the fitted stretch stays within 1 % of
    none, where without the prior it follows the can's proportions (its width-to-height
    ratio above 1.1)."""
    mesh, truth, _, observed, pixels = _stretched_can()
    options = dict(iterations=40, patience=10, axis=truth.rotation[:, 1], pixels=pixels,
                   stretch="radial", stretch_lr=0.05)  # fmt: skip
    held = render_and_compare(
        truth, mesh, observed, _crops("mitsuba"), shape_prior=100.0, **options
    )
    assert float(held.stretch.log().abs().max()) < 0.01, held.stretch
    free = render_and_compare(truth, mesh, observed, _crops("mitsuba"), **options)
    assert float(free.stretch[0] / free.stretch[1]) > 1.1, free.stretch


def test_patience_stops_a_refinement_only_after_its_fewest_steps():
    """From the truth of the ray-cast can of :func:`_stretched_can` (with its true shape:
    nothing left to fit) and a patience of 1: with ``min_iterations=1`` the refinement
    stops at the first step that is not 1 % below the best loss before it (the rule
    applied by hand to the returned losses); with ``min_iterations=9`` it takes at least
    9 steps; ``iterations`` still caps both."""
    _, truth, stretched, observed, pixels = _stretched_can()
    options = dict(axis=truth.rotation[:, 1], pixels=pixels, patience=1, iterations=40)

    def refined(**more):
        return render_and_compare(
            truth, stretched, observed, _crops("mitsuba"), **{**options, **more}
        )

    eager = refined(min_iterations=1)
    losses = eager.losses
    first_stall = next(
        k for k in range(2, len(losses) + 1) if not losses[k - 1] < 0.99 * min(losses[: k - 1])
    )
    assert eager.iterations == first_stall == len(losses) < 9, losses
    patient = refined(min_iterations=9)
    assert 9 <= patient.iterations == len(patient.losses) <= 40
    assert patient.losses[: eager.iterations] == losses  # the same steps until then
    assert refined(min_iterations=12, iterations=3).iterations == 3


@pytest.mark.parametrize(
    "options",
    [{"min_iterations": 0}, {"patience": 0}, {"iterations": 0}, {"min_iterations": 2.5}],
)
def test_refinement_refuses_step_counts_below_one(options):
    from catpose.errors import InputError

    mesh = template("can")
    truth, observed, _ = _case(mesh)
    name = next(iter(options))
    with pytest.raises(InputError, match=f"{name} must be an integer >= 1"):
        render_and_compare(truth, mesh, observed, _crops("mitsuba"), **options)


def test_refinement_from_a_part_start_fits_a_lid_out_of_reach_from_rest():
    """A laptop of the family's mean with its lid opened to 146 deg (the template's 110;
    the family's range 70-150), built by the family's construction and observed by
    trimesh ray casting at a known upright pose. Render-and-compare from the true pose of
    the template, in 16 steps of at most ~0.02 rad each: from the lid at rest it ends more
    than 10 deg short; from ``part_start`` = 0.5 rad (138.6 deg, what selection's lid
    hypotheses start from) it fits the lid within 3 deg and the moved template
    (renormalised) is below 0.2 of the template's Chamfer distance to the true shape
    (trimesh sampling, scipy). One step returns the start's motion itself."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation
    from catpose.shapes.parts import template_part

    mesh, part = template("laptop"), template_part("laptop")
    truth, _, _ = _case(mesh)
    instance, in_template_frame = mean_shape_with("laptop", "lid_angle_deg", 146.0)
    depth, owner = _ray_cast_scene([(truth.apply(in_template_frame), instance.faces)])
    mask = owner == 0
    observed, pixels = backproject(depth, INTRINSICS, mask), pixel_observation(depth, mask)

    def fitted(iterations=16, **options):
        return render_and_compare(truth, mesh, observed, _crops("mitsuba"), iterations,
                                  patience=16, axis=truth.rotation[:, 1], pixels=pixels,
                                  part=part, **options)  # fmt: skip

    from_rest, from_start = fitted(), fitted(part_start=0.5)
    assert part.parameter_value(from_rest.part) < 136.0, part.parameter_value(from_rest.part)
    assert abs(part.parameter_value(from_start.part) - 146.0) < 3.0
    moved = _normalised(part.move(mesh.vertices.double(), from_start.part))
    before = _surface_chamfer(TriangleMesh(mesh.vertices.double(), mesh.faces), instance)
    assert _surface_chamfer(TriangleMesh(moved, mesh.faces), instance) < 0.2 * before
    assert fitted(part_start=0.5, iterations=1).part == 0.5


def _bellied_can():
    """The can template with a belly (its radius times ``1 + 0.3 sin(pi t)`` at height
    fraction ``t``: a shape no stretch or lattice of the code makes exactly),
    renormalised, at the true pose of :func:`_case`, observed by trimesh ray casting."""
    from catpose.geometry import backproject
    from catpose.refine import pixel_observation

    mesh = template("can")
    vertices = mesh.vertices.double()
    t = (vertices[:, 1] - vertices[:, 1].min()) / (vertices[:, 1].max() - vertices[:, 1].min())
    belly = 1 + 0.3 * torch.sin(torch.pi * t)
    bellied = vertices * torch.stack((belly, torch.ones_like(belly), belly), 1)
    truth_mesh = TriangleMesh(_normalised(bellied), mesh.faces)
    truth, _, _ = _case(mesh)
    depth, owner = _ray_cast_scene([(truth.apply(truth_mesh.vertices), mesh.faces)])
    mask = owner == 0
    observed, pixels = backproject(depth, INTRINSICS, mask), pixel_observation(depth, mask)
    return mesh, truth, truth_mesh, observed, pixels


def test_the_lattice_bends_the_mesh_toward_a_shape_no_stretch_reaches():
    """Render-and-compare with the pose held (zero pose steps) and a lattice of degree 3,
    from the unbellied template at the true pose of a bellied can: the bent mesh
    (renormalised) is far closer to the true shape than the template is (Chamfer by
    trimesh sampling and scipy: 0.53 of it on an AMD EPYC, 2026-12-22; below 0.65 is
    asked, and 1 is what a fit that does not bend gets), the pose is exactly the
    start's, the offsets are per vertex (``(M, 3)``), and the kept step's objective is
    never above the start's."""
    from catpose.refine import stretched_shape

    mesh, truth, truth_mesh, observed, pixels = _bellied_can()
    result = render_and_compare(truth, mesh, observed, _crops("mitsuba"), iterations=40,
                                pixels=pixels, rotation_lr=0.0, translation_lr=0.0,
                                scale_lr=0.0, lattice=3)  # fmt: skip
    assert result.offsets is not None and result.offsets.shape == mesh.vertices.shape
    assert result.stretch is None and result.part is None
    np.testing.assert_array_equal(result.similarity.matrix().numpy(), truth.matrix().numpy())
    assert min(result.losses) <= result.losses[0]
    bent = TriangleMesh(mesh.vertices.double() + result.offsets, mesh.faces)
    _, shape = stretched_shape(result.similarity, bent, torch.ones(3, dtype=torch.float64))
    before = _surface_chamfer(TriangleMesh(mesh.vertices.double(), mesh.faces), truth_mesh)
    after = _surface_chamfer(shape, truth_mesh)
    assert after < 0.65 * before, (before, after)


def test_a_lattice_degree_or_prior_out_of_range_is_named():
    from catpose.errors import InputError

    mesh = template("can")
    truth, observed, _ = _case(mesh)
    for options, match in (({"lattice": -1}, "lattice"), ({"lattice": 2.0}, "lattice"),
                           ({"lattice": True}, "lattice"),  # not degree 1 by accident
                           ({"lattice": 2, "lattice_prior": -1.0}, "lattice_prior")):  # fmt: skip
        with pytest.raises(InputError, match=match):
            render_and_compare(truth, mesh, observed, _crops("mitsuba"), **options)
