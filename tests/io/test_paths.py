"""Paths read from dataset files cannot leave the dataset root."""

import json
import os

import pytest

from catpose.errors import CorruptFileError
from catpose.io.nocs import read_gt, read_nocs_meta
from catpose.io.paths import check_plain_name, resolve_inside


@pytest.mark.parametrize(
    "name", ["../secret.obj", "meshes/../../secret.obj", "/etc/passwd", "C:\\x.obj", "", 3, None]
)
def test_escaping_or_malformed_names_are_refused(tmp_path, name):
    with pytest.raises(CorruptFileError, match="gt.json"):
        resolve_inside(tmp_path, name, tmp_path / "0000_gt.json")


def test_names_inside_the_root_resolve_there(tmp_path):
    assert (
        resolve_inside(tmp_path, "meshes/a.obj", "x") == (tmp_path / "meshes" / "a.obj").resolve()
    )
    assert resolve_inside(tmp_path, "meshes/../b.obj", "x") == (tmp_path / "b.obj").resolve()


def test_a_symlink_out_of_the_root_is_refused(tmp_path):
    root, outside = tmp_path / "data", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    os.symlink(outside, root / "meshes")
    with pytest.raises(CorruptFileError, match="leaves the dataset folder"):
        resolve_inside(root, "meshes/a.obj", "x")


def _gt(mesh):
    return {
        "intrinsics": {"fx": 1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0, "width": 4, "height": 3},
        "instances": [
            {
                "instance_id": 1,
                "class_id": 6,
                "category": "mug",
                "sRT": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]],
                "size": [0.1, 0.1, 0.1],
                "handle_visible": True,
                "mesh": mesh,
            }
        ],
    }


def test_gt_json_with_an_escaping_mesh_path_is_corrupt(tmp_path):
    good = tmp_path / "0000_gt.json"
    good.write_text(json.dumps(_gt("meshes/scene0000_obj1.obj")))
    assert read_gt(good)["instances"][0]["mesh"] == "meshes/scene0000_obj1.obj"
    for mesh in ("../../../etc/passwd", "/etc/passwd"):
        bad = tmp_path / "0001_gt.json"
        bad.write_text(json.dumps(_gt(mesh)))
        with pytest.raises(CorruptFileError, match="0001_gt.json"):
            read_gt(bad)


@pytest.mark.parametrize(
    "change",
    [
        {"sRT": [[1, 0], [0, 1]]},
        {"sRT": [[float("nan")] * 4] * 4},
        {"size": "big"},
        {"instance_id": True},
        {"instance_id": "1"},
        {"mesh": None},
    ],
)
def test_gt_json_with_wrong_field_types_is_corrupt(tmp_path, change):
    gt = _gt("m.obj")
    gt["instances"][0].update(change)
    path = tmp_path / "0000_gt.json"
    path.write_text(json.dumps(gt))
    with pytest.raises(CorruptFileError, match="instance 0"):
        read_gt(path)


def test_gt_json_without_intrinsics_is_corrupt(tmp_path):
    path = tmp_path / "0000_gt.json"
    path.write_text(json.dumps({"instances": []}))
    with pytest.raises(CorruptFileError, match="intrinsics"):
        read_gt(path)


def test_nocs_meta_model_ids_are_plain_names(tmp_path):
    meta = tmp_path / "0000_meta.txt"
    meta.write_text("1 6 mug_brown\n2 1 02876657 bottle_x\n")
    assert read_nocs_meta(meta) == [(1, 6, "mug_brown"), (2, 1, "bottle_x")]
    meta.write_text("1 6 ../../../etc/passwd\n")
    with pytest.raises(CorruptFileError, match="plain model name"):
        read_nocs_meta(meta)
    with pytest.raises(CorruptFileError):
        check_plain_name("..", meta)
