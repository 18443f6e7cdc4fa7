"""Bad input to every CLI verb: one clear line on stderr naming the problem, exit code 2.

Each case crafts one bad file or argument next to otherwise valid inputs. Most cases
run ``catpose.cli.main`` in-process (an exception other than a catpose error would fail
the test with its traceback); a sample of them also runs the real console entry point
in a subprocess to check the exit status and that stderr holds no traceback.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml
from PIL import Image

from catpose.cli import main
from catpose.io.exr import write_depth_exr
from catpose.train.checkpoints import save_checkpoint

SMALL = "120.0,118.0,47.3,35.6,96,72"
CAMERA = "30.0,30.0,15.5,11.5"  # size from the image (32x24)


def _png(path, array):
    Image.fromarray(array).save(path)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Valid inputs of every verb and the bad variants the cases point at."""
    root = tmp_path_factory.mktemp("bad")
    f = {"root": root}
    depth_mm = np.zeros((24, 32), dtype=np.uint16)
    depth_mm[6:18, 8:24] = 800
    f["depth"] = _png(root / "depth.png", depth_mm)
    mask = np.full((24, 32), 255, dtype=np.uint8)
    mask[6:18, 8:24] = 1
    f["mask"] = _png(root / "mask.png", mask)
    f["garbage.png"] = root / "garbage.png"
    f["garbage.png"].write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 3)
    f["truncated.png"] = root / "truncated.png"
    f["truncated.png"].write_bytes(f["depth"].read_bytes()[:60])
    f["depth8.png"] = _png(root / "depth8.png", (depth_mm // 10).astype(np.uint8))
    f["zero.png"] = _png(root / "zero.png", np.zeros((24, 32), dtype=np.uint16))
    f["metres.png"] = _png(root / "metres.png", (depth_mm > 0).astype(np.uint16))  # 1 = "1 m"
    f["garbage.exr"] = root / "garbage.exr"
    f["garbage.exr"].write_bytes(b"v/1\x01" + bytes(100))
    for name, value in (("nan", np.nan), ("inf", np.inf), ("negative", -0.5), ("mm", 800.0)):
        depth = np.where(depth_mm > 0, 0.8, 0.0).astype(np.float32)
        depth[10, 10] = value
        f[f"{name}.exr"] = write_depth_exr(root / f"{name}.exr", depth)
    import OpenEXR

    f["noz.exr"] = root / "noz.exr"
    OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
        {"R": np.ones((24, 32), np.float32)},
    ).write(str(f["noz.exr"]))
    f["empty_mask.png"] = _png(root / "empty_mask.png", np.full((24, 32), 255, np.uint8))
    tiny = np.full((24, 32), 255, np.uint8)
    tiny[10, 10:13] = 1
    f["tiny_mask.png"] = _png(root / "tiny_mask.png", tiny)
    f["small_mask.png"] = _png(root / "small_mask.png", mask[:20, :30])
    f["mask16.png"] = _png(root / "mask16.png", mask.astype(np.uint16) * 300)
    # checkpoints
    (root / "run").mkdir()
    f["junk.ckpt"] = root / "junk.ckpt"
    f["junk.ckpt"].write_bytes(b"PK\x03\x04 definitely not a zip" * 5)
    f["deform.ckpt"] = root / "deform.ckpt"
    save_checkpoint(f["deform.ckpt"], {"stage": "deform", "model": {}})
    f["old.ckpt"] = root / "old.ckpt"
    torch.save({"format": "catpose-checkpoint", "version": 0, "stage": "register"}, f["old.ckpt"])
    f["foreign.ckpt"] = root / "foreign.ckpt"
    torch.save({"state_dict": {"w": torch.ones(2)}}, f["foreign.ckpt"])
    f["file"] = root / "a_file"
    f["file"].write_text("I am a file, not a folder\n")
    (root / "empty").mkdir()
    # YAML
    for name, text in {
        "spec_ok.yaml": yaml.safe_dump(
            {"views": 1, "intrinsics": SMALL, "sensor": "clean", "distance": [0.7, 0.9]}
        ),
        "bad.yaml": "views: [1, 2\n  : :",
        "binary.yaml": None,
        "spec_unknown.yaml": "colour: red\n",
        "spec_type.yaml": "views: two\n",
        "spec_list.yaml": "- 1\n- 2\n",
        "recipe_unknown.yaml": "seed: 1\nlearning_rate: 3\n",
        "recipe_type.yaml": "seed: one\n",
        "recipe_section.yaml": "data: 5\n",
    }.items():
        path = root / name
        if text is None:
            path.write_bytes(b"\xff\xfe\x00garbage\x80\x81")
        else:
            path.write_text(text)
        f[name] = path
    # a tiny synthetic dataset, and damaged copies of it
    data = root / "data"
    assert main(["synth", "--spec", str(f["spec_ok.yaml"]), "--out", str(data),
                 "--num-scenes", "1", "--quiet"]) == 0  # fmt: skip
    f["data"] = data
    return f


def _damaged_copy(files, name, edit):
    import shutil

    target = files["root"] / name
    if not target.exists():
        shutil.copytree(files["data"], target)
        edit(target)
    return target


def _escape_mesh(folder):
    for gt_path in folder.glob("*_gt.json"):
        gt = json.loads(gt_path.read_text())
        for inst in gt["instances"]:
            inst["mesh"] = "../../../../etc/passwd.obj"
        gt_path.write_text(json.dumps(gt))


def _nan_mesh(folder):
    for mesh in (folder / "meshes").glob("*.obj"):
        lines = mesh.read_text().splitlines()
        first = next(i for i, line in enumerate(lines) if line.startswith("v "))
        lines[first] = "v nan 0 0"
        mesh.write_text("\n".join(lines) + "\n")


def _flat_mesh(folder):  # every face of zero area: all vertices on one point
    for mesh in (folder / "meshes").glob("*.obj"):
        lines = [
            "v 0 0 0" if line.startswith("v ") else line for line in mesh.read_text().splitlines()
        ]
        mesh.write_text("\n".join(lines) + "\n")


def _unknown_category(folder):
    for gt_path in folder.glob("*_gt.json"):
        gt = json.loads(gt_path.read_text())
        for inst in gt["instances"]:
            inst["category"] = "teapot"
        gt_path.write_text(json.dumps(gt))


def _bad_json(folder):
    for gt_path in folder.glob("*_gt.json"):
        gt_path.write_text(gt_path.read_text()[:40])


def _wrong_size_depth(folder):
    for exr in folder.glob("*_depth.exr"):
        write_depth_exr(exr, np.full((10, 10), 0.8, np.float32))


def _estimate(
    f, depth="depth", mask="mask", model=None, category="mug", camera=CAMERA, out=None, extra=()
):
    return [
        "estimate", "--depth", str(f[depth]), "--mask", str(f[mask]), f"--intrinsics={camera}",
        *(["--category", category] if category else []), "--model", str(model or f["root"] / "run"),
        "--out", str(out or f["root"] / "out" / "result.json"), *extra,
    ]  # fmt: skip


def _meta(f, text):
    """A meta file for the one-instance mask (instance 1)."""
    path = f["root"] / f"meta_{abs(hash(text))}.txt"
    path.write_text(text)
    return ["--meta", str(path)]


def _synth(f, spec="spec_ok.yaml", n="1", out=None, workers="1"):
    return ["synth", "--spec", str(f[spec]), "--out", str(out or f["root"] / "synth_out"),
            "--num-scenes", n, "--workers", workers, "--quiet"]  # fmt: skip


def _train(f, config=None, data=None, stage="deform", extra=()):
    args = ["train", stage, "--data", str(data or f["data"]), "--out", str(f["root"] / "trun"),
            "--quiet", *extra]  # fmt: skip
    if config:
        args += ["--config", str(f[config])]
    return args


CASES = {
    # --- estimate: depth files
    "depth missing": (lambda f: _estimate(f, depth="root") [:2] + [str(f["root"] / "nope.png")] + _estimate(f)[3:], "nope.png: no such file"),
    "depth not a PNG": (lambda f: _estimate(f, depth="garbage.png"), "garbage.png: cannot read as PNG"),
    "depth truncated": (lambda f: _estimate(f, depth="truncated.png"), "truncated.png"),
    "depth 8-bit": (lambda f: _estimate(f, depth="depth8.png"), "need 16-bit single-channel"),
    "depth all zero": (lambda f: _estimate(f, depth="zero.png"), "zero everywhere"),
    "depth in metres": (lambda f: _estimate(f, depth="metres.png"), "is it in metres"),
    "exr corrupt": (lambda f: _estimate(f, depth="garbage.exr"), "cannot read as OpenEXR"),
    "exr without Z": (lambda f: _estimate(f, depth="noz.exr"), "has no 'Z' channel"),
    "exr NaN": (lambda f: _estimate(f, depth="nan.exr"), "NaN or infinite"),
    "exr inf": (lambda f: _estimate(f, depth="inf.exr"), "NaN or infinite"),
    "exr negative": (lambda f: _estimate(f, depth="negative.exr"), "negative values"),
    "exr in millimetres": (lambda f: _estimate(f, depth="mm.exr"), "in millimetres"),
    # --- estimate: masks, camera, category
    "mask missing": (lambda f: _estimate(f)[:4] + [str(f["root"] / "nomask.png")] + _estimate(f)[5:], "nomask.png: no such file"),
    "mask empty": (lambda f: _estimate(f, mask="empty_mask.png"), "no instance in the mask"),
    "mask tiny": (lambda f: _estimate(f, mask="tiny_mask.png"), "3 pixels with depth; at least 8"),
    "mask size": (lambda f: _estimate(f, mask="small_mask.png"), "is 30x20 but depth is 32x24"),
    "mask 16-bit": (lambda f: _estimate(f, mask="mask16.png"), "8-bit image of instance ids"),
    "camera size": (lambda f: _estimate(f, camera="30,30,15.5,11.5,64,48"), "intrinsics describe a 48x64"),
    "camera garbage": (lambda f: _estimate(f, camera="a,b,c,d"), "values must be numbers"),
    "camera negative focal": (lambda f: _estimate(f, camera="-30,30,15.5,11.5"), "fx and fy must be positive"),
    "unknown category": (lambda f: _estimate(f, category="teapot"), "teapot"),
    # --- estimate: which category each instance is (all checked before the model loads)
    "meta id not in the mask": (lambda f: _estimate(f, category=None, extra=_meta(f, "1 6 mug\n5 2 bowl\n")), "instance id(s) 5 not in the mask (it holds 1)"),
    "meta class id not a number": (lambda f: _estimate(f, category=None, extra=_meta(f, "1 mug m\n")), "line 1: ids must be integers"),
    "meta missing": (lambda f: _estimate(f, category=None, extra=["--meta", str(f["root"] / "nometa.txt")]), "nometa.txt: no such file"),
    "meta and category": (lambda f: _estimate(f, extra=_meta(f, "1 6 m\n")), "exactly one of --category, --meta or --categories (got --category and --meta)"),
    "no category source": (lambda f: _estimate(f, category=None), "give exactly one of --category, --meta or --categories"),
    "categories unknown name": (lambda f: _estimate(f, category=None, extra=["--categories", "1=teapot"]), "unknown category 'teapot'"),
    "categories id not a number": (lambda f: _estimate(f, category=None, extra=["--categories", "x=mug"]), "instance id 'x' is not a number"),
    "categories id not in the mask": (lambda f: _estimate(f, category=None, extra=["--categories", "1=mug,2=bowl"]), "instance id(s) 2 not in the mask"),
    # --- estimate: models
    "run folder empty": (lambda f: _estimate(f), "last.ckpt: no such file"),
    "run folder missing": (lambda f: _estimate(f, model=f["root"] / "norun"), "no such file"),
    "checkpoint corrupt": (lambda f: _estimate(f, model=f["junk.ckpt"]), "junk.ckpt: not a readable checkpoint"),
    "checkpoint of the other stage": (lambda f: _estimate(f, model=f["deform.ckpt"]), "a 'deform' checkpoint, expected 'register'"),
    "checkpoint of another version": (lambda f: _estimate(f, model=f["old.ckpt"]), "checkpoint version 0"),
    "checkpoint of another model": (lambda f: _estimate(f, model=f["foreign.ckpt"]), "not a catpose checkpoint"),
    "estimate output under a file": (lambda f: _estimate(f, out=f["file"] / "r.json"), "cannot create output folder"),
    # --- synth
    "spec missing": (lambda f: _synth(f)[:2] + [str(f["root"] / "nospec.yaml")] + _synth(f)[3:], "nospec.yaml: no such file"),
    "spec not YAML": (lambda f: _synth(f, spec="bad.yaml"), "not valid YAML"),
    "spec binary": (lambda f: _synth(f, spec="binary.yaml"), "binary.yaml: not valid YAML"),
    "spec unknown key": (lambda f: _synth(f, spec="spec_unknown.yaml"), "unknown scene spec keys: colour"),
    "spec wrong type": (lambda f: _synth(f, spec="spec_type.yaml"), "views must be an integer"),
    "spec not a mapping": (lambda f: _synth(f, spec="spec_list.yaml"), "must be a mapping"),
    "synth zero scenes": (lambda f: _synth(f, n="0"), "--num-scenes must be at least 1"),
    "synth negative scenes": (lambda f: _synth(f, n="-3"), "--num-scenes must be at least 1, got -3"),
    "synth zero workers": (lambda f: _synth(f, workers="0"), "--workers must be at least 1"),
    "synth output under a file": (lambda f: _synth(f, out=f["file"] / "sub"), "cannot create output folder"),
    # --- coarse-pc
    "coarse data missing": (lambda f: ["coarse-pc", "--data", str(f["root"] / "nodata")], "nodata: no such file"),
    "coarse data empty": (lambda f: ["coarse-pc", "--data", str(f["root"] / "empty")], "no *_gt.json frames"),
    "coarse zero views": (lambda f: ["coarse-pc", "--data", str(f["data"]), "--views", "0"], "--views must be at least 1"),
    "coarse mesh path escapes": (lambda f: ["coarse-pc", "--data", str(_damaged_copy(f, "escape", _escape_mesh)), "--quiet"], "leaves the dataset folder"),
    "coarse mesh with NaN": (lambda f: ["coarse-pc", "--data", str(_damaged_copy(f, "nanmesh", _nan_mesh)), "--views", "3", "--quiet"], "has NaN or infinite vertex"),
    "coarse gt.json corrupt": (lambda f: ["coarse-pc", "--data", str(_damaged_copy(f, "badjson", _bad_json)), "--quiet"], "_gt.json: not valid JSON"),
    # --- train
    "recipe missing": (lambda f: _train(f)[:2] + ["--config", str(f["root"] / "norecipe.yaml")] + _train(f)[2:], "norecipe.yaml: no such file"),
    "recipe not YAML": (lambda f: _train(f, "bad.yaml"), "not valid YAML"),
    "recipe unknown key": (lambda f: _train(f, "recipe_unknown.yaml"), "learning_rate"),
    "recipe wrong type": (lambda f: _train(f, "recipe_type.yaml"), "seed: expected an integer"),
    "recipe section not a mapping": (lambda f: _train(f, "recipe_section.yaml"), "data: expected a mapping"),
    "override unknown": (lambda f: _train(f, extra=["--set", "deform.optim.speed=3"]), "speed"),
    "override zero epochs": (lambda f: _train(f, extra=["--set", "deform.optim.epochs=0"]), "epochs must be at least 1"),
    "override negative batch": (lambda f: _train(f, extra=["--set", "data.batch_size=-2"]), "batch_size must be at least 1"),
    "train data missing": (lambda f: _train(f, data=f["root"] / "nodata"), "nodata: no such file"),
    "train data empty": (lambda f: _train(f, data=f["root"] / "empty"), "no *_gt.json (catpose) or *_meta.txt"),
    "train unknown category": (lambda f: _train(f, data=_damaged_copy(f, "teapot", _unknown_category)), "teapot"),
    "train depth of the wrong size": (lambda f: _train(f, data=_damaged_copy(f, "wrongsize", _wrong_size_depth)), "but the depth is 10x10"),
    "register deform checkpoint corrupt": (lambda f: _train(f, stage="register", extra=["--deform", str(f["junk.ckpt"])]), "not a readable checkpoint"),
    # --- eval
    "eval data missing": (lambda f: ["eval", "--data", str(f["root"] / "nodata"), "--out", str(f["root"] / "rep"), "--methods", "icp"], "nodata: no such file"),
    "eval data empty": (lambda f: ["eval", "--data", str(f["root"] / "empty"), "--out", str(f["root"] / "rep"), "--methods", "icp"], "no *_gt.json (catpose) or *_meta.txt"),
    "eval negative items": (lambda f: ["eval", "--data", str(f["data"]), "--out", str(f["root"] / "rep"), "--max-items", "-1"], "--max-items must be >= 0"),
    "eval no method": (lambda f: ["eval", "--data", str(f["data"]), "--out", str(f["root"] / "rep"), "--methods", ","], "--methods is empty"),
    "eval zero workers": (lambda f: ["eval", "--data", str(f["data"]), "--out", str(f["root"] / "rep"), "--methods", "icp", "--workers", "0"], "--workers must be at least 1, got 0"),
    "eval mesh path escapes": (lambda f: ["eval", "--data", str(_damaged_copy(f, "escape", _escape_mesh)), "--out", str(f["root"] / "rep"), "--methods", "icp", "--quiet"], "leaves the dataset folder"),
    "eval degenerate mesh": (lambda f: ["eval", "--data", str(_damaged_copy(f, "flat", _flat_mesh)), "--out", str(f["root"] / "rep"), "--methods", "icp", "--quiet"], "every face has zero area"),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_and_exit_code_2(files, case, capsys):
    build, expected = CASES[case]
    capsys.readouterr()
    code = main(build(files))
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    assert expected in lines[0], lines[0]
    assert lines[0].startswith("catpose ") and ": error: " in lines[0]


SUBPROCESS_CASES = [
    "exr NaN", "checkpoint corrupt", "spec unknown key", "coarse data empty", "recipe wrong type"
]  # fmt: skip


def test_the_console_script_prints_no_traceback(files):
    env = {**os.environ, "CATPOSE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    for case in SUBPROCESS_CASES:
        build, expected = CASES[case]
        result = subprocess.run(
            [sys.executable, "-m", "catpose.cli", *build(files)],
            env=env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert result.returncode == 2, (case, result.stderr)
        assert "Traceback" not in result.stderr, (case, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and expected in lines[0], (case, result.stderr)
