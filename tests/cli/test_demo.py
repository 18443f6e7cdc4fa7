"""``catpose demo`` and the CLI's error contract."""

import json
import subprocess
import sys

import numpy as np
import torch
import trimesh

from catpose.cli import main
from catpose.geometry import Intrinsics, backproject, load_mesh
from catpose.io.exr import read_depth_exr
from catpose.io.images import read_depth_png


def test_demo_writes_a_depth_image_consistent_with_its_pose_and_mesh(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "llvm_ad_rgb" in printed and "wrote" in printed
    record = json.loads((tmp_path / "pose.json").read_text())
    intr = Intrinsics(**record["intrinsics"])
    depth = read_depth_exr(tmp_path / "depth.exr")
    png = read_depth_png(tmp_path / "depth.png")
    assert depth.shape == (480, 640) and (depth > 0).sum() > 2000
    assert np.abs(png - depth).max() <= 0.0005 + 1e-6  # 1 mm quantisation
    # Independent check: back-projected pixels lie on the mesh moved by the stored sRT.
    mesh = load_mesh(tmp_path / "mesh.obj").to_trimesh()
    mesh.apply_transform(np.asarray(record["sRT"]))
    points = backproject(torch.from_numpy(depth), intr).numpy()
    _, distance, _ = trimesh.proximity.closest_point(mesh, points[::7])
    assert np.median(distance) < 1e-5 and np.percentile(distance, 95) < 5e-4


def test_cli_errors_are_one_line_and_exit_code_2(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "catpose.cli", "demo", "--out", str(tmp_path), "--distance", "-1"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--distance" in lines[0] and "Traceback" not in result.stderr


def test_help_explains_the_verbs():
    result = subprocess.run(
        [sys.executable, "-m", "catpose.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0 and "demo" in result.stdout
