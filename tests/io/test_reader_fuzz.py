"""Readers on random bytes: never a crash, never a foreign exception, only catpose errors.

Every reader gets arbitrary bytes and also mutations (truncation, flipped bytes) of a
valid file of its format, which reach deeper into the parsers than pure noise.
"""

import pickle

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from catpose.errors import CatposeError
from catpose.geometry import TriangleMesh
from catpose.io.bop import read_bop_scene
from catpose.io.exr import read_depth_exr, write_depth_exr
from catpose.io.images import read_png, write_depth_png
from catpose.io.jsonfile import read_json
from catpose.io.meshes import load_mesh, load_point_cloud, save_mesh
from catpose.io.nocs import load_nocs_pickle, read_gt, read_nocs_depth, read_nocs_meta
from catpose.scenes.spec import load_spec
from catpose.train.checkpoints import load_checkpoint, save_checkpoint
from catpose.train.config import load_config

FUZZ = settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _valid_samples(folder):
    """One valid file per format, to be mutated."""
    samples = {}
    write_depth_png(folder / "d.png", np.full((4, 5), 0.8))
    write_depth_exr(folder / "d.exr", np.full((4, 5), 0.8, dtype=np.float32))
    mesh = TriangleMesh(
        torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        torch.tensor([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]),
    )
    save_mesh(folder / "m.obj", mesh)
    save_mesh(folder / "m.ply", mesh)
    save_checkpoint(folder / "c.ckpt", {"stage": "deform", "model": {"w": torch.ones(3)}})
    for name in ("d.png", "d.exr", "m.obj", "m.ply", "c.ckpt"):
        samples[name] = (folder / name).read_bytes()
    samples["gt.json"] = b'{"intrinsics": {"fx": 1}, "instances": [{"mesh": "a.obj"}]}'
    samples["spec.yaml"] = b"name: t\nviews: 2\ndistance: [0.5, 0.9]\nsensor: clean\n"
    samples["recipe.yaml"] = b"seed: 1\ndata:\n  batch_size: 2\n"
    samples["meta.txt"] = b"1 6 mug_a\n2 1 02876657 bottle_b\n"
    samples["gt.pkl"] = pickle.dumps(
        {"gt_RTs": np.eye(4)[None], "gt_class_ids": np.array([1]), "gt_scales": np.ones((1, 3))}
    )
    return samples


READERS = {
    "d.png": [read_png, read_nocs_depth],
    "d.exr": [read_depth_exr],
    "m.obj": [load_mesh],
    "m.ply": [load_mesh, load_point_cloud],
    "c.ckpt": [load_checkpoint],
    "gt.json": [read_json, read_gt],
    "spec.yaml": [load_spec],
    "recipe.yaml": [load_config],
    "meta.txt": [read_nocs_meta],
    "gt.pkl": [load_nocs_pickle],
}


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    return _valid_samples(tmp_path_factory.mktemp("valid"))


def _only_catpose_errors(reader, path):
    try:
        reader(path)
    except CatposeError:
        pass  # the one kind of failure allowed
    # anything else propagates and fails the test, with the offending bytes shown


@pytest.mark.parametrize("name", sorted(READERS))
@FUZZ
@given(data=st.binary(max_size=300))
def test_random_bytes_raise_only_catpose_errors(tmp_path, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    for reader in READERS[name]:
        _only_catpose_errors(reader, path)


@pytest.mark.parametrize("name", sorted(READERS))
@FUZZ
@given(data=st.data())
def test_mutated_valid_files_raise_only_catpose_errors(tmp_path, samples, name, data):
    raw = bytearray(samples[name])
    cut = data.draw(st.integers(0, len(raw)), label="truncate at")
    raw = raw[:cut]
    for _ in range(data.draw(st.integers(0, 4), label="flips")):
        if raw:
            at = data.draw(st.integers(0, len(raw) - 1))
            raw[at] = data.draw(st.integers(0, 255))
    path = tmp_path / name
    path.write_bytes(bytes(raw))
    for reader in READERS[name]:
        _only_catpose_errors(reader, path)


@FUZZ
@given(camera=st.binary(max_size=200), truth=st.binary(max_size=200))
def test_bop_scene_files_of_random_bytes_raise_only_catpose_errors(tmp_path, camera, truth):
    (tmp_path / "scene_camera.json").write_bytes(camera)
    (tmp_path / "scene_gt.json").write_bytes(truth)
    _only_catpose_errors(read_bop_scene, tmp_path)


@FUZZ
@given(
    cameras=st.dictionaries(
        st.sampled_from(["0", "1", "x"]),
        st.one_of(
            st.none(),
            st.integers(),
            st.dictionaries(st.sampled_from(["cam_K"]), st.lists(st.floats(), max_size=10)),
        ),
        max_size=2,
    ),
    truths=st.dictionaries(
        st.sampled_from(["0", "1"]),
        st.lists(
            st.one_of(
                st.integers(),
                st.dictionaries(
                    st.sampled_from(["obj_id", "cam_R_m2c", "cam_t_m2c"]),
                    st.one_of(st.integers(), st.lists(st.floats(), max_size=9)),
                ),
            ),
            max_size=2,
        ),
        max_size=2,
    ),
)
def test_bop_scene_json_of_wrong_structure_raises_only_catpose_errors(tmp_path, cameras, truths):
    import json

    (tmp_path / "scene_camera.json").write_text(json.dumps(cameras))
    (tmp_path / "scene_gt.json").write_text(json.dumps(truths))
    _only_catpose_errors(read_bop_scene, tmp_path)


def test_a_pickle_that_would_run_code_is_refused_and_does_not_run(tmp_path):
    ran = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (open, (str(ran), "w"))

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"gt_RTs": Evil()}))
    with pytest.raises(CatposeError, match="refusing to load"):
        load_nocs_pickle(path)
    assert not ran.exists()
