"""NOCS formats: CAMERA's 3-channel depth, masks, meta, coord maps and safe pickles."""

import os
import pickle

import numpy as np
import pytest
from PIL import Image

from catpose.errors import CorruptFileError
from catpose.io.nocs import (
    decode_coord,
    encode_coord,
    load_nocs_pickle,
    read_coord_png,
    read_nocs_depth,
    read_nocs_mask,
    read_nocs_meta,
)


def test_camera25_three_channel_depth_decodes_like_the_nocs_code(tmp_path):
    mm = np.array([[0, 1234], [32001, 65000 // 2]], dtype=np.uint32)
    # The NOCS code: cv2 reads BGR, depth = bgr[..., 1] * 256 + bgr[..., 2]; in RGB that
    # is green * 256 + red.
    rgb = np.zeros((2, 2, 3), dtype=np.uint8)
    rgb[..., 1] = mm // 256
    rgb[..., 0] = mm % 256
    Image.fromarray(rgb).save(tmp_path / "d.png")
    depth = read_nocs_depth(tmp_path / "d.png")
    np.testing.assert_allclose(depth, [[0.0, 1.234], [0.0, 32.5]], atol=1e-6)
    Image.fromarray(np.array([[500, 0]], dtype=np.uint16)).save(tmp_path / "r.png")
    np.testing.assert_allclose(read_nocs_depth(tmp_path / "r.png"), [[0.5, 0.0]])


def test_masks_meta_and_coord_round_trip(tmp_path):
    mask = np.array([[255, 1], [2, 255]], dtype=np.uint8)
    Image.fromarray(np.stack([mask] * 3, -1)).save(tmp_path / "m.png")
    np.testing.assert_array_equal(read_nocs_mask(tmp_path / "m.png"), mask)
    (tmp_path / "meta.txt").write_text("1 6 mug_brown\n2 1 02876657 bottle_x\n")
    assert read_nocs_meta(tmp_path / "meta.txt") == [(1, 6, "mug_brown"), (2, 1, "bottle_x")]
    (tmp_path / "bad.txt").write_text("1 x y\n")
    with pytest.raises(CorruptFileError, match="line 1"):
        read_nocs_meta(tmp_path / "bad.txt")
    coord = np.random.default_rng(0).uniform(0, 1, (2, 2, 3))
    rgb = encode_coord(coord, mask)
    Image.fromarray(rgb).save(tmp_path / "c.png")
    back = read_coord_png(tmp_path / "c.png")
    fg = mask != 255
    assert np.abs(back[fg] - coord[fg]).max() <= 0.5 / 255 + 1e-9
    # The NOCS convention by hand: stored blue = 255 * (1 - z).
    assert abs(int(rgb[0, 1, 2]) - round(255 * (1 - coord[0, 1, 2]))) <= 1
    np.testing.assert_allclose(
        decode_coord(encode_coord(coord, np.zeros((2, 2)))), coord, atol=0.5 / 255 + 1e-9
    )


def test_ground_truth_pickles_load_but_code_does_not_run(tmp_path):
    gt = {
        "gt_RTs": np.eye(4)[None].repeat(2, 0),
        "gt_scales": np.ones((2, 3), dtype=np.float32),
        "gt_class_ids": np.array([1, 6]),
        "gt_handle_visibility": np.array([1, 0]),
        "image_path": "data/real/test/scene_1/0000",
    }
    (tmp_path / "gt.pkl").write_bytes(pickle.dumps(gt))
    loaded = load_nocs_pickle(tmp_path / "gt.pkl")
    np.testing.assert_array_equal(loaded["gt_class_ids"], [1, 6])
    assert loaded["gt_RTs"].shape == (2, 4, 4)

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"gt_RTs": Evil()}))
    with pytest.raises(CorruptFileError, match="refusing to load"):
        load_nocs_pickle(tmp_path / "evil.pkl")
    assert not marker.exists()
    (tmp_path / "junk.pkl").write_bytes(b"\x80\x04junk")
    with pytest.raises(CorruptFileError):
        load_nocs_pickle(tmp_path / "junk.pkl")


def test_instance_bbox_and_ground_truth_matching_by_hand():
    from catpose.errors import CorruptFileError
    from catpose.io.nocs import instance_bbox, match_nocs_ground_truth

    mask = np.zeros((6, 8), bool)
    mask[1:3, 2:7] = True  # rows 1-2, columns 2-6
    assert instance_bbox(mask).tolist() == [1, 2, 3, 7]  # y2, x2 exclusive
    gt = {
        "gt_class_ids": np.array([6, 1, 1]),
        "gt_bboxes": np.array([[1, 2, 3, 7], [10, 10, 20, 20], [12, 9, 22, 19]]),
        "gt_RTs": np.zeros((3, 4, 4)),
        "gt_scales": np.ones((3, 3)),
    }
    # class decides first; then the first row whose box is within 5 px in total (4 here)
    assert match_nocs_ground_truth([1, 6], [[11, 10, 21, 21], [1, 2, 3, 7]], gt) == [1, 0]
    assert match_nocs_ground_truth([1], [[13, 9, 22, 19]], gt) == [
        2
    ]  # 7 px from row 1, 1 px from row 2
    with pytest.raises(CorruptFileError, match="no ground-truth row of class 1"):
        match_nocs_ground_truth([1], [[30, 30, 40, 40]], gt)
    with pytest.raises(CorruptFileError, match="two instances"):
        match_nocs_ground_truth([6, 6], [[1, 2, 3, 7], [1, 2, 3, 8]], gt)
    with pytest.raises(CorruptFileError, match="gt_RTs"):
        match_nocs_ground_truth([1], [[1, 2, 3, 7]], {"gt_class_ids": [1], "gt_bboxes": [[0] * 4]})
