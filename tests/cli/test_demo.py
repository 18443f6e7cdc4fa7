"""``catpose demo`` end to end (tiny settings) and the CLI's error contract."""

import json
import subprocess
import sys

import yaml

from catpose.cli import main
from catpose.io.images import read_depth_png
from catpose.train import load_checkpoint

SMOKE = __import__("pathlib").Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"


def test_demo_runs_end_to_end_and_reuses_finished_steps(tmp_path, capsys):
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
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for name in ("metrics.json", "report.md", "mAP.png", "demo.json"):
        assert (out / name).is_file(), name
    assert any((out / "overlays").iterdir())
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["methods"]) == {"ours", "ours+icp", "icp"}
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
