"""Render-and-compare refinement moves a perturbed pose back toward the truth."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.eval.baselines import UPRIGHT
from catpose.eval.nocs_metrics import rotation_translation_error
from catpose.eval.refine import render_and_compare
from catpose.geometry import Intrinsics, Similarity
from catpose.render.crops import ObjectCropRenderer, make_renderer
from catpose.render.lift import lift
from catpose.shapes import template


@pytest.mark.parametrize("renderer", ["mitsuba"])
def test_refinement_reduces_the_pose_error(renderer):
    intrinsics = Intrinsics(150.0, 148.0, 63.3, 47.6, 128, 96)
    crops = ObjectCropRenderer(
        intrinsics,
        lambda k: (
            make_renderer(renderer, k, spp=2)
            if renderer == "mitsuba"
            else make_renderer(renderer, k)
        ),
        window=48,
    )
    mesh = template("camera")
    truth = Similarity(torch.tensor(0.15, dtype=torch.float64), UPRIGHT @ torch.tensor(Rotation.from_euler("y", 30, degrees=True).as_matrix()),
                       torch.tensor([0.01, 0.02, 0.6], dtype=torch.float64))  # fmt: skip
    # the observation: the true pose rendered by an independent (interior-only, many spp) render
    reference = make_renderer("mitsuba-interior", intrinsics, spp=16)
    out = reference.render(truth.apply(mesh.vertices.double()), mesh.faces, seed=1)
    observed = lift(out.depth, out.mask, intrinsics).double()
    start = Similarity(truth.scale * 1.08, truth.rotation @ torch.tensor(Rotation.from_euler("xy", [6, -8], degrees=True).as_matrix()),
                       truth.translation + torch.tensor([0.008, -0.006, 0.01], dtype=torch.float64))  # fmt: skip
    result = render_and_compare(start, mesh, observed, crops, iterations=40)
    before = rotation_translation_error(start.matrix().numpy(), truth.matrix().numpy(), "camera")
    after = rotation_translation_error(
        result.similarity.matrix().numpy(), truth.matrix().numpy(), "camera"
    )
    assert after[1] < 0.6 * before[1], (before, after)  # translation (cm)
    assert after[0] < before[0], (before, after)  # rotation (degrees)
    assert abs(float(result.similarity.scale / truth.scale) - 1) < 0.06
    assert min(result.losses) <= result.losses[0] and np.isfinite(result.losses).all()
