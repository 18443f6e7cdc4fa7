"""BOP scenewise layout: a generated scene read back (units, rotations, masks)."""

import json

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from catpose.errors import CorruptFileError, MissingFileError
from catpose.io.bop import read_bop_depth, read_bop_mask, read_bop_scene


def test_bop_scene_round_trip(tmp_path):
    scene = tmp_path / "000048"
    (scene / "depth").mkdir(parents=True)
    (scene / "mask_visib").mkdir()
    rotation = Rotation.random(random_state=1).as_matrix()
    cam = {"0": {"cam_K": [1066.8, 0, 312.99, 0, 1067.49, 241.31, 0, 0, 1], "depth_scale": 0.1}}
    gt = {
        "0": [
            {"obj_id": 5, "cam_R_m2c": rotation.ravel().tolist(), "cam_t_m2c": [12.0, -30.0, 850.0]}
        ]
    }
    (scene / "scene_camera.json").write_text(json.dumps(cam))
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    Image.fromarray(np.full((480, 640), 8500, dtype=np.uint16)).save(scene / "depth" / "000000.png")
    mask = np.zeros((480, 640), dtype=np.uint8)
    mask[100:200, 300:400] = 255
    Image.fromarray(mask).save(scene / "mask_visib" / "000000_000000.png")
    frames = read_bop_scene(scene)
    assert (
        len(frames) == 1 and frames[0].intrinsics.fx == 1066.8 and frames[0].intrinsics.cy == 241.31
    )
    obj = frames[0].objects[0]
    assert obj.obj_id == 5
    np.testing.assert_allclose(obj.pose[:3, :3], rotation)
    np.testing.assert_allclose(obj.pose[:3, 3], [0.012, -0.03, 0.85])
    np.testing.assert_allclose(read_bop_depth(scene, frames[0]), 0.85, atol=1e-6)  # 8500 * 0.1 mm
    assert read_bop_mask(scene, frames[0], obj).sum() == 100 * 100


def test_bop_errors_name_the_file(tmp_path):
    with pytest.raises(MissingFileError, match="scene_camera.json"):
        read_bop_scene(tmp_path)
    (tmp_path / "scene_camera.json").write_text("{not json")
    with pytest.raises(CorruptFileError, match="scene_camera.json"):
        read_bop_scene(tmp_path)
