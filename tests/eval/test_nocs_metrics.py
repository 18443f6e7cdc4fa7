"""NOCS metrics against hand-worked cases and a replica of the reference IoU formula."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from catpose.eval.nocs_metrics import (
    Detection,
    GroundTruthBox,
    ap_curves,
    compute_3d_iou,
    match_predictions,
    rotation_translation_error,
    summarize,
    voc_ap,
)


def srt(rotation=None, translation=(0, 0, 0), scale=1.0):
    m = np.eye(4)
    m[:3, :3] = scale * (np.eye(3) if rotation is None else np.asarray(rotation))
    m[:3, 3] = translation
    return m


def reference_formula_iou(srt_1, size_1, srt_2, size_2):
    """The widely copied NOCS code, written out: min/max over axis 0 of 3x8 corners."""

    def corners(size):
        x, y, z = np.asarray(size) / 2
        c = np.array([[x, y, z], [x, y, -z], [-x, y, z], [-x, y, -z],
                      [x, -y, z], [x, -y, -z], [-x, -y, z], [-x, -y, -z]]).T  # fmt: skip
        return c

    def place(c, m):
        h = np.vstack([c, np.ones((1, c.shape[1]))])
        p = m @ h
        return p[:3] / p[3]

    b1, b2 = place(corners(size_1), srt_1), place(corners(size_2), srt_2)
    max1, min1, max2, min2 = b1.max(0), b1.min(0), b2.max(0), b2.min(0)
    overlap = np.prod(np.maximum(np.minimum(max1, max2) - np.maximum(min1, min2), 0))
    return overlap / (np.prod(max1 - min1) + np.prod(max2 - min2) - overlap)


@pytest.mark.parametrize("shift", [(0, 0, 0), (0.2, 0, 0), (0.1, -0.2, 0.15), (3.0, -2.0, 5.0)])
def test_nested_boxes_have_the_volume_ratio_in_correct_mode(shift):
    outer, inner = np.array([1.0, 1.0, 1.0]), np.array([0.5, 0.4, 0.5])
    ratio = np.prod(inner) / np.prod(outer)
    # the inner box moves inside the outer one, or both move together
    both = np.array(shift) if max(abs(s) for s in shift) > 1 else np.zeros(3)
    inner_shift = np.zeros(3) if both.any() else np.array(shift)
    a = srt(translation=both + inner_shift)
    b = srt(translation=both)
    assert compute_3d_iou(a, inner, b, outer, "camera") == pytest.approx(ratio)
    # sRT scale multiplies both boxes: the ratio stays
    assert compute_3d_iou(
        srt(translation=both, scale=2), inner, srt(translation=both, scale=2), outer, "laptop"
    ) == pytest.approx(ratio)
    legacy = compute_3d_iou(a, inner, b, outer, "camera", mode="legacy")
    assert legacy == pytest.approx(reference_formula_iou(a, inner, b, outer))


def test_legacy_mode_depends_on_translation_and_correct_mode_does_not():
    size = np.array([0.3, 0.2, 0.25])
    rot = Rotation.from_euler("y", 20, degrees=True).as_matrix()
    values = {mode: [compute_3d_iou(srt(rot, (x, 0, 1)), size, srt(np.eye(3), (x + 0.02, 0, 1)), size, "camera", mode=mode)
                     for x in (0.0, 0.5, 2.0)] for mode in ("correct", "legacy")}  # fmt: skip
    assert np.ptp(values["correct"]) < 1e-9
    assert np.ptp(values["legacy"]) > 1e-3


def test_symmetric_iou_takes_the_best_rotation_about_y():
    size = np.array([0.2, 0.5, 0.6])  # not square in x-z: rotation about y matters
    truth = srt()
    turned = srt(Rotation.from_euler("y", 90, degrees=True).as_matrix())
    assert compute_3d_iou(turned, size, truth, size, "bottle") == pytest.approx(1.0)
    assert compute_3d_iou(turned, size, truth, size, "camera") < 0.5
    assert compute_3d_iou(turned, size, truth, size, "mug", handle_visible=False) == pytest.approx(
        1.0
    )
    assert compute_3d_iou(turned, size, truth, size, "mug", handle_visible=True) < 0.5


def test_rotation_errors_ignore_rotation_about_y_for_symmetric_classes():
    base = Rotation.from_euler("xyz", [10, 30, -20], degrees=True)
    spun = base * Rotation.from_euler("y", 73, degrees=True)
    tilted = spun * Rotation.from_euler("x", 10, degrees=True)
    a, b, c = (srt(r.as_matrix(), (0.1, 0.2, 0.9), 0.3) for r in (base, spun, tilted))
    assert rotation_translation_error(b, a, "bottle")[0] == pytest.approx(0, abs=1e-6)
    assert rotation_translation_error(c, a, "can")[0] == pytest.approx(10, abs=1e-6)
    assert rotation_translation_error(b, a, "camera")[0] == pytest.approx(73, abs=1e-6)
    assert rotation_translation_error(b, a, "mug", handle_visible=True)[0] == pytest.approx(
        73, abs=1e-6
    )
    assert rotation_translation_error(b, a, "mug", handle_visible=False)[0] == pytest.approx(
        0, abs=1e-6
    )
    moved = srt(base.as_matrix(), (0.1, 0.23, 0.94), 5.0)  # scale does not matter
    assert rotation_translation_error(moved, a, "camera") == pytest.approx((0.0, 5.0), abs=1e-4)


def test_voc_ap_by_hand():
    # score order TP FP TP TP FP, 4 truths: precision 1 .5 .667 .75 .6, recall .25 .25 .5 .75 .75
    # envelope at recall steps .25 -> 1, .5 -> .75, .75 -> .75: AP = .25 + .1875 + .1875
    assert voc_ap(np.array([1, 0, 1, 1, 0], bool), 4) == pytest.approx(0.625)
    assert voc_ap(np.array([], bool), 3) == 0.0 and voc_ap(np.array([1], bool), 0) == 0.0


def test_matching_takes_truths_by_score_and_ap_curves_summarize():
    size = np.array([0.2, 0.3, 0.2])
    truths = [GroundTruthBox("im0", "camera", srt(translation=(0, 0, 1)), size),
              GroundTruthBox("im0", "camera", srt(translation=(0.5, 0, 1)), size)]  # fmt: skip
    exact = Detection("im0", "camera", srt(translation=(0, 0, 1)), size, score=0.9)
    duplicate = Detection("im0", "camera", srt(translation=(0.01, 0, 1)), size, score=0.8)
    rotated = Detection(
        "im0",
        "camera",
        srt(Rotation.from_euler("y", 7, degrees=True).as_matrix(), (0.5, 0, 1)),
        size,
        score=0.5,
    )
    matches = match_predictions([duplicate, exact, rotated], truths, 0.5)
    assert matches[0][:2] == (1, 0)  # the higher score takes truth 0
    assert matches[1][:2] == (0, -1)  # the duplicate finds it taken and truth 1 too far
    assert matches[2][:2] == (2, 1)
    summary = summarize(ap_curves([exact, rotated], truths))
    cam = summary["per_category"]["camera"]
    assert cam["IoU25"] == pytest.approx(100.0)
    assert cam["10deg5cm"] == pytest.approx(100.0)
    assert cam["5deg5cm"] == pytest.approx(50.0)  # one of two truths within 5 degrees
    assert summary["mean"]["5deg5cm"] == pytest.approx(50.0)


def test_legacy_pose_ap_leaves_out_what_iou_did_not_match_as_the_reference_does():
    """Hand-worked: A exact on truth 1 (score 0.8), B in an image with no truth (0.9), C
    20 deg off truth 2 (0.7), truth 3 has no prediction. Correct mode ranks B, A, C over
    3 truths: precision 1/2 at recall 1/3 -> AP 16.7 at 10 deg 5 cm. The reference code
    keeps only IoU-matched pairs (A, C; truths 1, 2): precision 1 at recall 1/2 -> 50."""
    from catpose.eval.nocs_metrics import Detection, GroundTruthBox, ap_curves

    def srt(x, degrees=0.0):
        m = np.eye(4)
        c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
        m[:3, :3] = 0.3 * np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        m[:3, 3] = [x, 0.0, 1.0]
        return m

    size = np.array([0.6, 0.3, 0.7])
    truths = [GroundTruthBox("f", "laptop", srt(-0.5), size),
              GroundTruthBox("f", "laptop", srt(0.0), size),
              GroundTruthBox("f", "laptop", srt(0.5), size)]  # fmt: skip
    preds = [Detection("f", "laptop", srt(-0.5), size, 0.8),
             Detection("g", "laptop", srt(0.0), size, 0.9),
             Detection("f", "laptop", srt(0.0, 20.0), size, 0.7)]  # fmt: skip
    correct = ap_curves(preds, truths, "correct").pose["laptop"]
    legacy = ap_curves(preds, truths, "legacy").pose["laptop"]
    assert correct[(10.0, 5.0)] == pytest.approx(100 / 6)
    assert legacy[(10.0, 5.0)] == pytest.approx(50.0)
    # at 30 deg C is right too: legacy 100 (both kept pairs), correct (1/2 + 2/3)/3
    assert ap_curves(preds, truths, "legacy").rotation["laptop"][30] == pytest.approx(100.0)
