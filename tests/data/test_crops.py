"""Object-crop dataset: points on the instance, guarded ground truth, determinism."""

import numpy as np
import pytest
import torch
import trimesh
import yaml

from catpose.cli import main
from catpose.data import GroundTruthAccessError, ObjectCropDataset
from catpose.geometry import Similarity, load_mesh


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("crops")
    spec = root / "spec.yaml"
    spec.write_text(
        yaml.safe_dump(
            {
                "views": 2,
                "intrinsics": "150.0,148.0,63.3,47.6,128,96",
                "sensor": "clean",
                "distance": [0.6, 0.8],
            }
        )
    )
    assert (
        main(
            ["synth", "--spec", str(spec), "--out", str(root / "d"), "--num-scenes", "2", "--quiet"]
        )
        == 0
    )
    return root / "d"


def test_points_lie_on_the_instance_mesh(dataset_dir):
    data = ObjectCropDataset(dataset_dir, num_points=256, ground_truth=True)
    assert len(data) > 0
    for i in range(min(len(data), 6)):
        item = data[i]
        assert item["points"].shape == (256, 3) and item["points"].dtype == torch.float32
        truth = item["ground_truth"]
        mesh = load_mesh(dataset_dir / truth.mesh).to_trimesh()
        obj = Similarity.from_matrix(truth.sRT).inverse().apply(item["points"].double()).numpy()
        _, distance, _ = trimesh.proximity.closest_point(mesh, obj)
        assert np.percentile(distance, 95) < 0.01  # object units: 1 % of the diagonal
        assert item["template_faces"].shape[1] == 3


def test_training_view_withholds_ground_truth_and_is_deterministic(dataset_dir):
    train = ObjectCropDataset(dataset_dir, num_points=64, seed=3)
    item = train[0]
    with pytest.raises(GroundTruthAccessError, match="ground_truth=False"):
        _ = item["ground_truth"].sRT
    again = ObjectCropDataset(dataset_dir, num_points=64, seed=3)[0]
    assert torch.equal(item["points"], again["points"])
    assert item["coarse"] is None  # coarse-pc has not run on this folder


def test_missing_folder_is_a_clear_error(tmp_path):
    from catpose.errors import MissingFileError

    with pytest.raises(MissingFileError):
        ObjectCropDataset(tmp_path / "none")
    with pytest.raises(MissingFileError, match="gt.json"):
        ObjectCropDataset(tmp_path)
