"""``catpose demo`` end to end (tiny settings) and the CLI's error contract."""

import json
import subprocess
import sys

import pytest
import yaml

from catpose.cli import main
from catpose.io.images import read_depth_png
from catpose.train import load_checkpoint

SMOKE = __import__("pathlib").Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """A tiny demo run (mugs and bowls): ``(run folder, its argv, what it printed)``."""
    tmp_path = tmp_path_factory.mktemp("demo")
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        yaml.safe_dump(
            {"views": 2, "objects": [1, 2], "categories": ["mug", "bowl"], "sensor": "clean",
             "intrinsics": "150.0,148.0,63.3,47.6,128,96", "distance": [0.6, 0.8]}
        )
    )  # fmt: skip
    out = tmp_path / "run"
    argv = ["demo", "--out", str(out), "--spec", str(spec), "--config", str(SMOKE),
            "--train-scenes", "3", "--test-scenes", "1", "--coarse-views", "4", "--quiet"]  # fmt: skip
    import contextlib
    import io

    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(argv) == 0
    return out, argv, printed.getvalue()


def test_demo_runs_end_to_end_and_reuses_finished_steps(demo_run, tmp_path, capsys):
    out, argv, printed = demo_run
    for name in ("metrics.json", "report.md", "mAP.png", "demo.json"):
        assert (out / name).is_file(), name
    assert any((out / "overlays").iterdir())
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["methods"]) == {"ours", "ours+icp", "ours+rc", "icp"}
    test_frames = sorted((out / "data" / "test").glob("*_gt.json"))
    truth_instances = sum(len(json.loads(f.read_text())["instances"]) for f in test_frames)
    for method in metrics["methods"].values():
        assert 0 <= method["mean"]["IoU50"] <= 100
    assert "| icp |" in printed and "demo finished" in printed
    # the run folder is a model for `catpose estimate`
    frame = test_frames[0].name.replace("_gt.json", "")
    data = out / "data" / "test"
    category = json.loads(test_frames[0].read_text())["instances"][0]["category"]
    result = tmp_path / "poses.json"
    assert main(["estimate", "--depth", str(data / f"{frame}_depth.png"), "--mask",
                 str(data / f"{frame}_mask.png"), "--intrinsics", "150.0,148.0,63.3,47.6,128,96",
                 "--category", category, "--model", str(out), "--out", str(result)]) == 0  # fmt: skip
    assert json.loads(result.read_text())
    assert read_depth_png(data / f"{frame}_depth.png").shape == (96, 128)
    # a second run reuses every finished step: checkpoints and frames untouched
    ckpt = out / "register" / "last.ckpt"
    before = ckpt.read_bytes(), (out / "data" / "train" / "coarse" / "summary.json").stat().st_mtime
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("done already") == 6 and "| icp |" in printed
    after = ckpt.read_bytes(), (out / "data" / "train" / "coarse" / "summary.json").stat().st_mtime
    assert before == after
    assert load_checkpoint(ckpt, "register")["progress"]["epoch"] == 2
    assert truth_instances >= 1


def test_cli_errors_are_one_line_and_exit_code_2(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "catpose.cli", "demo", "--out", str(tmp_path), "--train-scenes", "0"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--train-scenes" in lines[0] and "Traceback" not in result.stderr


def test_help_explains_the_verbs():
    result = subprocess.run(
        [sys.executable, "-m", "catpose.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and "demo" in result.stdout


def test_estimate_poses_every_instance_of_a_multi_category_frame(demo_run, tmp_path, capsys):
    """``--meta`` gives each instance its own category; ``--categories`` the same by hand;
    meshes and the overlay are written. The oracle is the frame's ground truth."""
    import numpy as np
    from PIL import Image

    from catpose.io.meshes import load_mesh

    out, _, _ = demo_run
    spec = yaml.safe_load((out.parent / "spec.yaml").read_text())
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump({**spec, "objects": [3, 3], "views": 1}))
    for seed in range(8):  # the first seed whose frame shows a mug and a bowl
        data = tmp_path / f"frame{seed}"
        assert main(["synth", "--spec", str(tmp_path / "spec.yaml"), "--out", str(data),
                     "--num-scenes", "1", "--seed", str(seed), "--quiet"]) == 0  # fmt: skip
        gt_path = sorted(data.glob("*_gt.json"))[0]
        frame = gt_path.name.replace("_gt.json", "")
        truth = {i["instance_id"]: i for i in json.loads(gt_path.read_text())["instances"]}
        mask = np.asarray(Image.open(data / f"{frame}_mask.png"))
        visible = {i for i in truth if int((mask == i).sum()) >= 20}
        if len({truth[i]["category"] for i in visible}) == 2:
            break
    assert len({truth[i]["category"] for i in visible}) == 2
    common = ["estimate", "--depth", str(data / f"{frame}_depth.png"), "--mask",
              str(data / f"{frame}_mask.png"), "--intrinsics", "150.0,148.0,63.3,47.6,128,96",
              "--model", str(out)]  # fmt: skip
    # a meta that lists only the visible instances (a NOCS meta names every instance)
    meta = tmp_path / "meta.txt"
    meta.write_text("".join(f"{i} {truth[i]['class_id']} m{i}\n" for i in sorted(visible)))
    poses = tmp_path / "poses.json"
    argv = common + ["--meta", str(meta), "--out", str(poses), "--mesh-dir", str(tmp_path / "m"),
                     "--viz", str(tmp_path / "viz.png")]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(poses.read_text())
    by_id = {r["instance_id"]: r for r in result["instances"]}
    assert set(by_id) == visible
    for i, r in by_id.items():
        assert r["category"] == truth[i]["category"]
        srt = np.array(r["sRT"])
        true_srt = np.array(truth[i]["sRT"])
        # the pose sits on its own object: within half the object's size of the truth
        assert np.linalg.norm(srt[:3, 3] - true_srt[:3, 3]) < 0.5 * truth[i]["scale"]
        # it stands upright on the table found in the depth (the objects' true +y)
        up, true_up = srt[:3, 1], true_srt[:3, 1]
        assert up @ true_up / np.linalg.norm(up) / np.linalg.norm(true_up) > np.cos(np.radians(1))
        mesh = load_mesh(r["mesh"])
        extents = (mesh.vertices.amax(0) - mesh.vertices.amin(0)).numpy()
        np.testing.assert_allclose(extents, r["box_extents"], atol=1e-5)
    overlay = np.asarray(Image.open(tmp_path / "viz.png"))
    assert overlay.shape == (96, 128, 3)
    # --categories by hand: the same instances, the same categories; one left out is named
    first, *rest = sorted(visible)
    spec = ",".join(f"{i}={truth[i]['category']}" for i in rest)
    capsys.readouterr()
    assert main(common + ["--categories", spec, "--out", str(tmp_path / "p2.json")]) == 0
    err = capsys.readouterr().err
    again = {r["instance_id"]: r["category"] for r in
             json.loads((tmp_path / "p2.json").read_text())["instances"]}  # fmt: skip
    assert again == {i: truth[i]["category"] for i in rest}
    assert f"{first} (not listed)" in err and len(err.strip().splitlines()) == 1
    # no refinement: the network's own pose, turned upright on the table (true +y within 1 deg)
    assert main(common + ["--meta", str(meta), "--refine", "none", "--out", str(tmp_path / "p3.json")]) == 0  # fmt: skip
    for r in json.loads((tmp_path / "p3.json").read_text())["instances"]:
        up, true_up = np.array(r["sRT"])[:3, 1], np.array(truth[r["instance_id"]]["sRT"])[:3, 1]
        assert up @ true_up / np.linalg.norm(up) / np.linalg.norm(true_up) > np.cos(np.radians(1))
