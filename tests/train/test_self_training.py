"""Self-training through render-verified pseudo-poses (``register.self_training``).

Oracles: poses built by hand (the places a pseudo-pose gives are the object points it
was built from), the loss of the template-view path it must reduce to when no crop is
kept, and training runs on clean vs label-scrambled data (identical weights and
pseudo-poses: no label is read) and straight vs resumed at a round's start.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from catpose.errors import ConfigError
from catpose.train import RegisterStage, load_checkpoint, load_config
from catpose.train.batches import collate_crops, epoch_batches
from catpose.train.config import stage_epochs
from catpose.train.datasets import training_datasets
from catpose.train.self_training import (
    PseudoPoses,
    SelfTrainingConfig,
    load_pseudo_poses,
    pseudo_places,
    round_of_epoch,
    save_pseudo_poses,
)

SMOKE = Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"
# template views on (self-training continues them), one round of one epoch, every
# estimated crop kept so the pseudo-pose path is exercised on the tiny data
SELF_TRAINING = [
    "register.template_views.weight=1.0",
    "register.loss.geometric=0.0",
    "register.loss.correspondence=0.0",
    "register.self_training.rounds=1",
    "register.self_training.epochs=1",
    "register.self_training.threshold=0.0",
]


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def test_pseudo_places_are_the_object_points_the_pose_was_built_from():
    rng = np.random.default_rng(3)
    rotations = Rotation.random(4, random_state=5).as_matrix()
    scales = rng.uniform(0.05, 0.4, 4)
    offsets = rng.normal(0, 0.3, (4, 3)) + [0, 0, 0.8]
    matrices = np.tile(np.eye(4), (4, 1, 1))
    matrices[:, :3, :3] = scales[:, None, None] * rotations
    matrices[:, :3, 3] = offsets
    local = rng.normal(0, 0.3, (4, 50, 3))
    camera = np.einsum("bij,bnj->bni", matrices[:, :3, :3], local) + offsets[:, None]
    places = pseudo_places(torch.from_numpy(matrices), torch.from_numpy(camera).float())
    assert places.dtype == torch.float32 and places.shape == (4, 50, 3)
    np.testing.assert_allclose(places.numpy(), local, atol=2e-5)


@pytest.mark.parametrize(
    ("epoch", "expected"),
    [(0, None), (9, None), (10, 0), (14, 0), (15, 1), (19, 1), (20, None), (100, None)],
)
def test_round_of_epoch_follows_the_warmup_and_the_rounds(epoch, expected):
    config = SelfTrainingConfig(rounds=2, epochs=5)
    assert round_of_epoch(epoch, 10, config) == expected
    assert round_of_epoch(epoch, 10, SelfTrainingConfig(rounds=0)) is None


def test_the_stage_trains_the_warmup_epochs_then_every_round():
    config = load_config(SMOKE, [*SELF_TRAINING, "register.self_training.rounds=3"])
    assert stage_epochs(config, "register") == 2 + 3 * 1
    assert stage_epochs(config, "deform") == 2
    assert stage_epochs(load_config(SMOKE), "register") == 2


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("register.self_training.threshold=1.5", "threshold must be in [0, 1]"),
        ("register.self_training.refine=ransac", "refine must be one of none, icp, rc, select"),
        ("register.self_training.epochs=0", "epochs must be at least 1"),
        ("register.self_training.rounds=-1", "rounds must be at least 0"),
        ("register.self_training.lr=0", "lr must be positive"),
    ],
)
def test_bad_self_training_values_name_the_key(override, message):
    with pytest.raises(ConfigError) as info:
        load_config(SMOKE, [*SELF_TRAINING, override])
    assert f"register.self_training.{message}" in str(info.value)


@pytest.mark.parametrize("refine", ["none", "icp", "rc", "select"])
def test_every_inference_refinement_can_make_the_pseudo_poses(refine):
    from catpose.pipeline import REFINEMENTS

    assert refine in REFINEMENTS
    config = load_config(SMOKE, [*SELF_TRAINING, f"register.self_training.refine={refine}"])
    assert config.register.self_training.refine == refine


def test_self_training_without_template_views_is_refused():
    with pytest.raises(ConfigError, match="template_views.weight > 0"):
        load_config(SMOKE, ["register.self_training.rounds=1"])  # smoke: weight 0


def test_pseudo_poses_round_trip_and_refuse_another_dataset(tmp_path):
    poses = PseudoPoses(
        torch.eye(4, dtype=torch.float64).repeat(3, 1, 1) * 2,
        torch.tensor([0.2, 0.9, 0.0], dtype=torch.float64),
        torch.tensor([True, True, False]),
    )
    save_pseudo_poses(tmp_path / "p.pt", poses)
    back = load_pseudo_poses(tmp_path / "p.pt", 3)
    assert all(torch.equal(a, b) for a, b in zip(poses, back, strict=True))
    assert back.kept(0.5).tolist() == [False, True, False]
    assert back.kept(0.0).tolist() == [True, True, False]  # never a failed estimate
    with pytest.raises(ConfigError, match="pseudo-poses of 3 crops.*has 5"):
        load_pseudo_poses(tmp_path / "p.pt", 5)


def _stage_and_batch(crops, smoke_run, overrides):
    config = load_config(SMOKE, overrides)
    train, _ = training_datasets(config, crops)
    stage = RegisterStage(config, load_checkpoint(smoke_run / "deform" / "last.ckpt"))
    indices = epoch_batches(train.categories, 2, 0, 0)[0]
    return stage, train, collate_crops([train[i] for i in indices], indices)


def test_with_no_crop_kept_the_loss_is_the_template_view_loss(crops, smoke_run):
    torch.manual_seed(0)
    stage, train, batch = _stage_and_batch(crops, smoke_run, SELF_TRAINING)
    with torch.no_grad():
        plain, plain_parts = stage.loss(batch, 7)
        count = len(train)
        stage.pseudo = PseudoPoses(  # every crop scored below the threshold of 0.5
            torch.eye(4, dtype=torch.float64).repeat(count, 1, 1),
            torch.full((count,), 0.4, dtype=torch.float64),
            torch.ones(count, dtype=torch.bool),
        )
        stage.config.register.self_training.threshold = 0.5
        none_kept, parts = stage.loss(batch, 7)
    assert float(none_kept) == float(plain) and "pseudo" not in parts
    assert parts["pseudo_rows"] == 0 and parts["views"] == plain_parts["views"]


def test_pseudo_term_pulls_the_features_of_real_crops_to_their_pseudo_places(crops, smoke_run):
    """With true poses as pseudo-poses (a stand-in for perfect ones), training on the
    pseudo term alone lowers it, and only rows at the threshold enter it."""
    torch.manual_seed(0)
    stage, train, batch = _stage_and_batch(
        crops, smoke_run, [*SELF_TRAINING, "register.template_views.weight=1.0e-9"]
    )
    config = stage.config
    from catpose.data import ObjectCropDataset

    labelled = ObjectCropDataset(  # the same crops (same seed and index), with their labels
        crops, config.data.num_points, config.data.min_pixels, ground_truth=True,
        seed=config.seed, coarse_points=config.data.coarse_points,
    )  # fmt: skip
    count = len(train)
    matrices = torch.eye(4, dtype=torch.float64).repeat(count, 1, 1)
    for j in batch["indices"]:
        item = labelled[train.indices[j]]
        assert torch.equal(item["points"], train[j]["points"])
        matrices[j] = item["ground_truth"].sRT.double()
    scores = torch.zeros(count, dtype=torch.float64)
    scores[batch["indices"][0]] = 1.0  # only the first row of the batch is kept
    stage.pseudo = PseudoPoses(matrices, scores, torch.ones(count, dtype=torch.bool))
    stage.config.register.self_training.threshold = 0.5
    assert stage._kept_rows(batch) == [0]
    optimizer = torch.optim.Adam(stage.net.parameters(), lr=1e-3)
    history = []
    for _ in range(30):
        loss, parts = stage.loss(batch, 0)
        assert parts["pseudo_rows"] == 1
        history.append(parts["pseudo"])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert np.mean(history[-5:]) < 0.8 * np.mean(history[:5]), history


def test_self_training_reads_no_pose_label_and_resumes_at_a_round_exactly(
    crops, smoke_run, tmp_path, run_cli, scrambled_copy
):
    """Clean vs scrambled labels: identical pseudo-poses and weights. A run stopped
    before its round and resumed with it equals the straight run."""
    deform = smoke_run / "deform" / "last.ckpt"
    common = ["train", "register", "--config", SMOKE, "--quiet", "--deform", deform,
              "--set", "data.val_fraction=0", *_sets(SELF_TRAINING)]  # fmt: skip
    scrambled = scrambled_copy(crops, tmp_path / "scrambled_data")
    for name, data in (("clean", crops), ("scrambled", scrambled)):
        result = run_cli(*common, "--data", data, "--out", tmp_path / name)
        assert result.returncode == 0, result.stderr
    runs = [tmp_path / n / "register" for n in ("clean", "scrambled")]
    pseudo = [load_pseudo_poses(r / "pseudo_round0.pt", len(training_datasets(
        load_config(SMOKE, ["data.val_fraction=0"]), crops)[0])) for r in runs]  # fmt: skip
    assert int(pseudo[0].kept(0.0).sum()) > 0  # the pseudo-pose path ran
    assert all(torch.equal(a, b) for a, b in zip(*pseudo, strict=True))
    records = [json.loads(x) for x in (runs[0] / "log.jsonl").read_text().splitlines()]
    assert any(r["kind"] == "train" and r.get("pseudo_rows", 0) > 0 for r in records)
    a, b = (load_checkpoint(r / "last.ckpt")["model"] for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # stopped after the warm-up epochs, resumed with the round
    first = run_cli(*common, "--data", crops, "--out", tmp_path / "resumed",
                 "--set", "register.self_training.rounds=0")  # fmt: skip
    assert first.returncode == 0, first.stderr
    resumed = run_cli(*common, "--data", crops, "--out", tmp_path / "resumed", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    c = load_checkpoint(tmp_path / "resumed" / "register" / "last.ckpt")["model"]
    assert all(torch.equal(a[k], c[k]) for k in a)


def test_consistency_selection_scores_true_poses_above_wrong_ones(crops, smoke_run):
    """``select_by: consistency``: the validation's score of a network that outputs the
    true poses is well above one that outputs them turned 90 degrees, and ``val_loss`` is
    one minus it (the lower, the better)."""
    from catpose.geometry import Similarity
    from catpose.train.stages import DirectResult

    config = load_config(SMOKE, ["register.select_by=consistency"])
    _, val = training_datasets(config, crops)
    stage = RegisterStage(config, load_checkpoint(smoke_run / "deform" / "last.ckpt"))
    turn = torch.eye(4, dtype=torch.float64)
    turn[:3, :3] = torch.from_numpy(Rotation.from_euler("x", 90, degrees=True).as_matrix())

    def posing(wrong):
        def forward(net, batch, step):
            truth = val[step - 10**9]["ground_truth"].sRT.double()
            pose = truth @ turn if wrong else truth
            template = stage.templates.get(batch["category"])["vertices"][None]
            similarity = Similarity.from_matrix(pose[None].float())
            return template, DirectResult(similarity, torch.ones(1, dtype=torch.bool))

        return forward

    results = {}
    for wrong in (False, True):
        stage.forward = posing(wrong)
        results[wrong] = stage.validate(val, 4)
    right, turned = results[False], results[True]
    assert right["acc_10deg5cm"] == 100.0 and turned["acc_10deg5cm"] == 0.0  # as built
    # (128 observed points and a 32-pixel render on this data keep even the truth's
    # recall low: about 0.35 against 0.11)
    assert right["consistency"] > 2 * turned["consistency"] + 0.05, (right, turned)
    assert right["val_loss"] == pytest.approx(1 - right["consistency"])
    assert right["val_loss"] < turned["val_loss"]
    with pytest.raises(ConfigError, match="select_by must be geo or consistency"):
        load_config(SMOKE, ["register.select_by=labels"])


def test_upright_pseudo_poses_read_no_label_and_stand_on_the_table(
    crops, smoke_run, tmp_path, run_cli, scrambled_copy
):
    """With ``support``, the pseudo-poses are kept upright on the plane found in the depth:
    clean vs label-scrambled data give identical pseudo-poses, and each one's +y is the
    object's true +y (the oracle: the synth labels of the clean copy)."""
    from catpose.data import ObjectCropDataset
    from catpose.geometry import Similarity

    deform = smoke_run / "deform" / "last.ckpt"
    common = ["train", "register", "--config", SMOKE, "--quiet", "--deform", deform,
              "--set", "data.val_fraction=0", *_sets(SELF_TRAINING),
              "--set", "register.self_training.support=true",
              "--set", "register.self_training.refine=icp"]  # fmt: skip
    scrambled = scrambled_copy(crops, tmp_path / "scrambled_data")
    for name, data in (("clean", crops), ("scrambled", scrambled)):
        result = run_cli(*common, "--data", data, "--out", tmp_path / name)
        assert result.returncode == 0, result.stderr
    config = load_config(SMOKE, ["data.val_fraction=0", "register.self_training.support=true"])
    train, _ = training_datasets(config, crops)
    pseudo = [load_pseudo_poses(tmp_path / n / "register" / "pseudo_round0.pt", len(train))
              for n in ("clean", "scrambled")]  # fmt: skip
    assert all(torch.equal(a, b) for a, b in zip(*pseudo, strict=True))
    labelled = ObjectCropDataset(crops, config.data.num_points, config.data.min_pixels,
                                 ground_truth=True, seed=config.seed)  # fmt: skip
    estimated = torch.nonzero(pseudo[0].estimated).flatten().tolist()
    assert estimated
    for row in estimated:
        pose = Similarity.from_matrix(pseudo[0].matrices[row])
        truth = Similarity.from_matrix(labelled[train.indices[row]]["ground_truth"].sRT.double())
        cosine = float(pose.rotation[:, 1] @ truth.rotation[:, 1])
        assert cosine > np.cos(np.radians(1.5)), row
