"""Fixtures of the training tests: a tiny generated dataset and a trained stage 1."""

from pathlib import Path

import pytest
import yaml

from catpose.cli import main

SMOKE = Path(__file__).resolve().parents[2] / "training" / "smoke.yaml"


@pytest.fixture(scope="session")
def crops(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    spec = root / "spec.yaml"
    spec.write_text(
        yaml.safe_dump(
            {
                "views": 3,
                "intrinsics": "150.0,148.0,63.3,47.6,128,96",
                "sensor": "clean",
                "distance": [0.6, 0.8],
                "categories": ["mug", "bowl"],
            }
        )
    )
    data = root / "d"
    assert (
        main(["synth", "--spec", str(spec), "--out", str(data), "--num-scenes", "4", "--quiet"])
        == 0
    )
    # 8 views per instance, the missing ones rendered: complete clouds, as the method needs
    assert main(["coarse-pc", "--data", str(data), "--views", "8", "--quiet"]) == 0
    return data


@pytest.fixture(scope="session")
def smoke_run(crops, tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    assert (
        main(
            [
                "train",
                "deform",
                "--config",
                str(SMOKE),
                "--data",
                str(crops),
                "--out",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    return run
