"""Checkpoints: safe loading and clear errors."""

import pickle

import pytest
import torch

from catpose.errors import CorruptFileError, MissingFileError
from catpose.train.checkpoints import load_checkpoint, save_checkpoint


def test_round_trip_and_stage_check(tmp_path):
    path = tmp_path / "a.ckpt"
    save_checkpoint(path, {"stage": "deform", "model": {"w": torch.arange(3.0)}})
    state = load_checkpoint(path, "deform")
    assert torch.equal(state["model"]["w"], torch.arange(3.0))
    assert not list(tmp_path.glob("*.tmp*"))  # atomic: no temp file left
    with pytest.raises(CorruptFileError, match="expected 'register'"):
        load_checkpoint(path, "register")


def test_corrupt_foreign_and_unsafe_files_are_refused(tmp_path):
    with pytest.raises(MissingFileError):
        load_checkpoint(tmp_path / "none.ckpt")
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(CorruptFileError, match="not a readable checkpoint"):
        load_checkpoint(junk)
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CorruptFileError, match="not a catpose checkpoint"):
        load_checkpoint(foreign)
    old = tmp_path / "old.ckpt"
    torch.save({"format": "catpose-checkpoint", "version": 0}, old)
    with pytest.raises(CorruptFileError, match="version 0"):
        load_checkpoint(old)

    class Evil:
        def __reduce__(self):
            return (print, ("code ran",))

    evil = tmp_path / "evil.ckpt"
    with open(evil, "wb") as handle:
        pickle.dump({"format": "catpose-checkpoint", "x": Evil()}, handle, protocol=2)
    with pytest.raises(CorruptFileError):
        load_checkpoint(evil)  # weights_only=True refuses to call print
