"""Training end to end on a tiny generated dataset: both stages learn, resume after
SIGKILL is exact, 2-process DDP equals one process, and no pose label is read."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from catpose.cli import main
from catpose.train import DeformStage, RegisterStage, load_checkpoint, load_config
from catpose.train.batches import collate_crops, epoch_batches
from catpose.train.datasets import training_datasets
from catpose.train.stages import load_deform_net

SMOKE = Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"


def _weights(path):
    return load_checkpoint(path)["model"]


def _strict_json_lines(path):
    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    return [json.loads(line, parse_constant=refuse) for line in path.read_text().splitlines()]


def test_smoke_training_of_both_stages(crops, smoke_run, run_cli):
    run = smoke_run
    code = main(
        ["train", "register", "--config", str(SMOKE), "--data", str(crops), "--out", str(run),
         "--deform", str(run / "deform" / "last.ckpt"), "--quiet"]
    )  # fmt: skip
    assert code == 0
    for stage in ("deform", "register"):
        folder = run / stage
        assert {"config.yaml", "last.ckpt", "best.ckpt", "log.jsonl"} <= {
            p.name for p in folder.iterdir()
        }
        assert load_config(folder / "config.yaml") == load_config(SMOKE)
        records = _strict_json_lines(folder / "log.jsonl")
        assert any(r["kind"] == "train" for r in records) and any(
            r["kind"] == "val" for r in records
        )
        assert load_checkpoint(folder / "last.ckpt", stage)["progress"]["epoch"] == 2
    val = [r for r in _strict_json_lines(run / "deform" / "log.jsonl") if r["kind"] == "val"][-1]
    assert val["cd_x1e3"] > 0 and val["template_cd_x1e3"] > 0
    bad = run_cli("train", "register", "--config", SMOKE, "--data", crops, "--out", run,
               "--deform", run / "register" / "last.ckpt")  # fmt: skip
    assert (
        bad.returncode == 2 and "expected 'deform'" in bad.stderr and "Traceback" not in bad.stderr
    )


def _mean_loss(stage, data, batches, step=0):
    with torch.no_grad():
        return sum(
            float(
                stage.loss(collate_crops([data[i] for i in b]), step)[1][
                    "cd" if stage.name == "deform" else "geo"
                ]
            )
            for b in batches
        ) / len(batches)


def test_deformation_lowers_the_chamfer_to_the_coarse_cloud(crops):
    config = load_config(SMOKE, ["deform.surface_points=1024"])
    torch.manual_seed(0)
    train, _ = training_datasets(config, crops)
    stage = DeformStage(config)
    batches = epoch_batches(train.categories, 2, 0, 0)[:4]
    before = _mean_loss(stage, train, batches)
    optimizer = torch.optim.Adam(stage.net.parameters(), lr=1e-3)
    for step in range(60):
        loss, _ = stage.loss(collate_crops([train[i] for i in batches[step % 4]]), step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = _mean_loss(stage, train, batches)
    assert after < 0.9 * before, (before, after)  # 150 steps: about 0.66


def test_registration_lowers_the_geometric_loss(crops, smoke_run):
    """Gradient descent through the whole path (render -> Umeyama -> soft matches ->
    features) lowers L_geo (each of four batches trained alone from the same start, its
    random draws fixed; one group of all K pairs, so no discrete group choice flips the
    pose between steps). The path is rough: on a single symmetric bowl the loss can rise
    for a while, so the claim is about the four together (measured: 0.82 of the start)."""
    config = load_config(
        SMOKE, ["register.model.train_groups=1", "register.model.train_group_size=64"]
    )
    torch.manual_seed(0)
    train, _ = training_datasets(config, crops)
    stage = RegisterStage(config, load_checkpoint(smoke_run / "deform" / "last.ckpt"))
    start = {k: v.clone() for k, v in stage.net.state_dict().items()}
    first, last = [], []
    for indices in epoch_batches(train.categories, 2, 0, 0)[:4]:
        stage.net.load_state_dict(start)
        batch = collate_crops([train[i] for i in indices])
        optimizer = torch.optim.Adam(stage.net.parameters(), lr=1e-4)
        history = []
        for _ in range(40):
            loss, parts = stage.loss(batch, 0)
            history.append(parts["geo"])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        first.append(history[0])
        last.append(sum(history[-5:]) / 5)
    assert sum(last) < 0.9 * sum(first), (first, last)


def test_template_views_train_features_that_generalise_to_new_views(crops, smoke_run):
    """Trained on rendered template views only (no rendering loss), the contrastive loss
    falls on views never trained on (other random poses, the held-out step seeds)."""
    config = load_config(
        SMOKE,
        ["register.template_views.weight=1.0", "register.loss.geometric=0.0",
         "register.loss.correspondence=0.0"],
    )  # fmt: skip
    torch.manual_seed(0)
    train, _ = training_datasets(config, crops)
    stage = RegisterStage(config, load_checkpoint(smoke_run / "deform" / "last.ckpt"))
    batches = epoch_batches(train.categories, 2, 0, 0)[:3]
    collated = [collate_crops([train[i] for i in b]) for b in batches]

    def held_out():
        with torch.no_grad():
            parts = [stage.loss(b, 10**6 + i)[1] for i, b in enumerate(collated)]
        assert all("geo" not in p for p in parts)  # nothing rendered
        return sum(p["views"] for p in parts) / len(parts)

    before = held_out()
    optimizer = torch.optim.Adam(stage.net.parameters(), lr=1e-3)
    for step in range(45):
        loss, _ = stage.loss(collated[step % 3], step)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    after = held_out()
    assert after < 0.9 * before, (before, after)
    # with the paper's terms weighted, one forward serves both: every part is present
    mixed = RegisterStage(
        load_config(SMOKE, ["register.template_views.weight=1.0"]),
        load_checkpoint(smoke_run / "deform" / "last.ckpt"),
    )
    loss, parts = mixed.loss(collated[0], 0)
    loss.backward()
    assert {"geo", "wcorr", "views"} <= set(parts) and torch.isfinite(loss)
    assert parts["loss"] == pytest.approx(
        10 * parts["geo"] + 0.1 * parts["wcorr"] + parts["views"], rel=1e-5
    )


def test_resume_after_sigkill_mid_epoch_reaches_the_same_weights(crops, tmp_path, run_cli):
    args = ["train", "deform", "--config", SMOKE, "--data", crops, "--quiet",
            "--set", "deform.optim.max_steps_per_epoch=8"]  # fmt: skip
    straight = run_cli(*args, "--out", tmp_path / "a")
    assert straight.returncode == 0, straight.stderr
    env = {**os.environ, "CATPOSE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "catpose.cli", *map(str, args), "--out", str(tmp_path / "b")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    last = tmp_path / "b" / "deform" / "last.ckpt"
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if last.is_file():
            try:
                progress = load_checkpoint(last)["progress"]
            except Exception:
                progress = {"epoch": 0, "step_in_epoch": 0}
            if progress["epoch"] == 0 and progress["step_in_epoch"] >= 3:
                break
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL  # killed, not finished
    killed_at = load_checkpoint(last)["progress"]
    assert killed_at["epoch"] == 0 and 0 < killed_at["step_in_epoch"] < 8  # mid-epoch
    resumed = run_cli(*args, "--out", tmp_path / "b", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    a, b = _weights(tmp_path / "a" / "deform" / "last.ckpt"), _weights(last)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_two_process_gloo_ddp_matches_one_process_with_the_same_global_batch(
    crops, tmp_path, run_cli
):
    common = ["train", "deform", "--config", str(SMOKE), "--data", str(crops), "--quiet",
              "--set", "data.batch_size=2", "--set", "data.val_fraction=0"]  # fmt: skip
    single = run_cli(*common, "--out", tmp_path / "one")
    assert single.returncode == 0, single.stderr
    env = {**os.environ, "CATPOSE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    ddp = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
         "-m", "catpose.cli", *common, "--out", str(tmp_path / "two")],
        env=env, capture_output=True, text=True,
    )  # fmt: skip
    assert ddp.returncode == 0, ddp.stderr[-3000:]
    other = run_cli(*common, "--out", tmp_path / "other", "--set", "seed=1")
    assert other.returncode == 0, other.stderr
    nets = [
        load_deform_net(load_checkpoint(tmp_path / n / "deform" / "last.ckpt"))[0]
        for n in ("one", "two", "other")
    ]
    train, _ = training_datasets(load_config(SMOKE, ["data.val_fraction=0"]), crops)
    items = [train[i] for i in range(4)]
    # compared as functions (the offsets they predict), not weight by weight: the float32
    # all-reduce sums in another order than one process, and Adam's normalised step turns
    # that rounding on a near-zero gradient into an lr-sized weight difference that
    # changes nothing the network computes
    with torch.no_grad():
        outputs = [
            torch.cat(
                [
                    net(i["template_vertices"][None].float(), i["points"][None]).flatten()
                    for i in items
                ]
            )
            for net in nets
        ]
    same_batch = float((outputs[0] - outputs[1]).abs().max())
    other_seed = float((outputs[0] - outputs[2]).abs().max())
    assert same_batch < 0.05 * other_seed, (same_batch, other_seed)


def test_training_reads_no_pose_label(crops, tmp_path, run_cli, scrambled_copy):
    """Scrambling every pose label of the training folder changes nothing."""
    scrambled = scrambled_copy(crops, tmp_path / "scrambled")
    common = ["train", "deform", "--config", SMOKE, "--quiet", "--set", "data.val_fraction=0"]
    for name, data in (("clean", crops), ("scrambled", scrambled)):
        result = run_cli(*common, "--data", data, "--out", tmp_path / name)
        assert result.returncode == 0, result.stderr
    a = _weights(tmp_path / "clean" / "deform" / "last.ckpt")
    b = _weights(tmp_path / "scrambled" / "deform" / "last.ckpt")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_with_networks_of_another_size_is_a_clear_error(crops, tmp_path, run_cli):
    first = run_cli("train", "deform", "--config", SMOKE, "--data", crops, "--out", tmp_path, "--quiet",
                 "--set", "deform.optim.epochs=1", "--set", "deform.optim.max_steps_per_epoch=1")  # fmt: skip
    assert first.returncode == 0, first.stderr
    other = run_cli("train", "deform", "--config", SMOKE, "--data", crops, "--out", tmp_path, "--quiet",
                 "--resume", "--set", "deform.model.head=[16]")  # fmt: skip
    assert (
        other.returncode == 2
        and "cannot resume" in other.stderr
        and "Traceback" not in other.stderr
    )


def test_a_category_with_fewer_crops_than_a_batch_is_named_in_a_warning(crops, tmp_path):
    """Batches are full and of one category, so such a category would silently not train."""
    config = load_config(SMOKE, ["data.val_fraction=0"])
    train, _ = training_datasets(config, crops)
    counts = {c: train.categories.count(c) for c in set(train.categories)}
    small, large = min(counts, key=counts.get), max(counts, key=counts.get)
    assert counts[small] < counts[large], counts  # the fixture's mugs and bowls differ
    args = ["train", "deform", "--config", str(SMOKE), "--data", str(crops), "--quiet",
            "--out", str(tmp_path), "--set", "data.val_fraction=0",
            "--set", f"data.batch_size={counts[small] + 1}",
            "--set", "deform.optim.epochs=1", "--set", "deform.optim.max_steps_per_epoch=1"]  # fmt: skip
    with pytest.warns(UserWarning, match="not trained on") as record:
        assert main(args) == 0
    message = str(record[0].message)
    assert small in message and large not in message, message


def test_stage_two_fast_paths_compute_the_step_they_replace(crops, smoke_run):
    """Stage 2 remembers each crop's frozen deformation and the ray-cast template, reads
    only features when its losses need no pose, and keeps read crops in memory: the loss
    and every gradient of a step must equal those of the direct computation (DeformNet on
    the batch, casting the posed mesh, the full registration forward, the crops read
    again)."""
    import catpose.train.stages as stages

    overrides = ["register.template_views.weight=1.0", "register.loss.geometric=0.0",
                 "register.loss.correspondence=0.0"]  # fmt: skip
    config = load_config(SMOKE, overrides)
    train, _ = training_datasets(config, crops)
    indices = epoch_batches(train.categories, 2, 0, 0)[0]
    assert train[indices[0]] is not train[indices[0]]  # callers get their own dict
    reread = train.dataset[train.indices[indices[0]]]
    assert torch.equal(train[indices[0]]["points"], reread["points"])
    batch = collate_crops([train[i] for i in indices], indices)

    def step(stage):
        loss, _ = stage.loss(batch, 3)
        grads = torch.autograd.grad(loss, [p for p in stage.net.parameters()])
        return loss.detach(), grads

    checkpoint = load_checkpoint(smoke_run / "deform" / "last.ckpt")
    torch.manual_seed(0)
    fast = RegisterStage(config, checkpoint)
    step(fast)  # fills the caches
    fast_loss, fast_grads = step(fast)

    torch.manual_seed(0)
    direct = RegisterStage(config, checkpoint)

    def deform_directly(category, vertices, points):
        with torch.no_grad():
            return vertices + direct.deform_net(vertices, points)

    direct._frozen_deformation = deform_directly
    original_view = stages.render_template_view
    full_forward = direct.net.forward
    try:
        stages.render_template_view = lambda *a, cache_key=None, **k: original_view(*a, **k)
        direct.net.forward = lambda *a, features_only=False, **k: full_forward(*a, **k)
        direct_loss, direct_grads = step(direct)
    finally:
        stages.render_template_view = original_view
    assert torch.allclose(fast_loss, direct_loss, rtol=1e-4), (fast_loss, direct_loss)
    # float32 rounding only (the gradient of a bias before a centring is ~0 either way)
    got = torch.cat([g.reshape(-1) for g in fast_grads])
    expected = torch.cat([g.reshape(-1) for g in direct_grads])
    assert float((got - expected).norm()) <= 1e-4 * float(expected.norm())
