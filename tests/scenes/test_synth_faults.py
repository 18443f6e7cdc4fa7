"""`catpose synth` under faults: SIGKILL at a random moment, a full disk, a path that
cannot be a folder. The oracle is an uninterrupted run of the same spec and seed."""

import errno
import os
import random
import signal
import subprocess
import sys
import time

import pytest
import yaml

from catpose.cli import main

SPEC = {"views": 2, "intrinsics": "120.0,118.0,47.3,35.6,96,72", "sensor": "structured_light",
        "distance": [0.7, 0.9], "objects": [1, 2]}  # fmt: skip
SCENES = 4


def _files(folder):
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()
    }


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "spec.yaml"
    path.write_text(yaml.safe_dump(SPEC))
    return path


def _args(spec, out):
    return ["synth", "--spec", str(spec), "--out", str(out), "--num-scenes", str(SCENES),
            "--seed", "3", "--quiet"]  # fmt: skip


def test_sigkill_at_a_random_moment_then_rerun_gives_identical_files(spec, tmp_path):
    reference = tmp_path / "reference"
    assert main(_args(spec, reference)) == 0
    expected = _files(reference)
    total = SCENES * SPEC["views"]
    assert sum(name.endswith("_gt.json") for name in expected) == total
    rng = random.Random(os.getpid() ^ int(time.time()))
    env = {**os.environ, "CATPOSE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    out = tmp_path / "killed"
    # Kill once some frames are complete, after a random extra delay (mid-frame, mid-write
    # or between frames: wherever it lands). A warm frame takes ~50 ms here, so the kill
    # lands at least three frames before the end; should the machine be faster still, a
    # kill after the last frame is also a valid case (then nothing may be lost at all).
    wanted = rng.randint(1, total - 3)
    process = subprocess.Popen(
        [sys.executable, "-m", "catpose.cli", *_args(spec, out)],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.time() + 120
    while time.time() < deadline and process.poll() is None:
        if len(list(out.glob("*_gt.json"))) >= wanted:
            break
        time.sleep(0.005)
    time.sleep(rng.uniform(0.0, 0.05))
    process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL, "synth finished before it could be killed"
    survived = _files(out)
    complete = [name for name in survived if name.endswith("_gt.json")]
    assert wanted <= len(complete) <= total
    for name, data in survived.items():  # what survived is either final or a temporary
        if not name.split("/")[-1].startswith("."):
            assert data == expected[name], name
    # at most the frame in progress is lost: every frame with gt.json is whole
    for gt in complete:
        stem = gt[: -len("_gt.json")]
        for part in ("depth.png", "depth.exr", "mask.png", "coord.png", "meta.txt"):
            assert f"{stem}_{part}" in survived
    assert main(_args(spec, out)) == 0
    assert _files(out) == expected  # identical bytes, and no stray temporary file


def test_a_full_disk_is_a_clear_error_and_leaves_no_half_written_file(
    spec, tmp_path, capsys, monkeypatch
):
    import catpose.io.atomic as atomic

    real_replace = os.replace
    calls = {"n": 0}

    def replace_until_full(src, dst):
        calls["n"] += 1
        if calls["n"] > 5:  # the disk fills up after a few files
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace_until_full)
    out = tmp_path / "full"
    code = main(_args(spec, out))
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "No space left on device" in err[0] and "cannot write" in err[0]
    names = [p.name for p in out.rglob("*") if p.is_file()]
    assert not [n for n in names if n.startswith(".")], names  # no temporary left behind
    assert len(names) == 5  # exactly the files whose rename succeeded
    monkeypatch.setattr(atomic.os, "replace", real_replace)
    assert main(_args(spec, out)) == 0  # space freed: the rerun completes


def test_an_unwritable_output_is_a_clear_error(spec, tmp_path, capsys, monkeypatch):
    import tempfile

    import catpose.io.atomic as atomic

    def refuse(*args, **kwargs):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    # root ignores chmod, so the read-only folder is simulated where the file is created
    monkeypatch.setattr(atomic.tempfile, "mkstemp", refuse)
    out = tmp_path / "readonly"
    assert main(_args(spec, out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Permission denied" in err[0], err
    assert not [p for p in out.rglob("*") if p.is_file()]
    monkeypatch.setattr(atomic.tempfile, "mkstemp", tempfile.mkstemp)
