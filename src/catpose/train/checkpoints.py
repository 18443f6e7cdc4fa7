"""Checkpoints: atomic writes, strict loading with ``torch.load(weights_only=True)``.

A checkpoint is a dict of tensors and plain containers only::

    {"format": "catpose-checkpoint", "version": 1, "stage": "deform"|"register",
     "model": state_dict, "optimizer": ..., "scheduler": ..., "progress": {...},
     "config": resolved config mapping, "torch_rng": ByteTensor, "metrics": {...}}
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import torch

from catpose.errors import CorruptFileError, MissingFileError
from catpose.io.atomic import atomic_write_bytes

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "save_checkpoint", "load_checkpoint"]

CHECKPOINT_FORMAT = "catpose-checkpoint"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write ``state`` (plus the format header) to ``path`` atomically."""
    buffer = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state}, buffer)
    atomic_write_bytes(Path(path), buffer.getvalue())


def load_checkpoint(path: str | os.PathLike, stage: str | None = None) -> dict[str, Any]:
    """Load a catpose checkpoint safely (no code runs: ``weights_only=True``).

    Args:
        path: The ``.ckpt`` file.
        stage: Required stage (``deform`` or ``register``), or None for any.

    Raises:
        MissingFileError: no such file.
        CorruptFileError: unreadable, not a catpose checkpoint, another version, or of
            another stage.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for damaged or unsafe files
        raise CorruptFileError(
            path, f"not a readable checkpoint ({type(exc).__name__}: {exc})"
        ) from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CorruptFileError(path, "not a catpose checkpoint")
    if state.get("version") != CHECKPOINT_VERSION:
        raise CorruptFileError(
            path,
            f"checkpoint version {state.get('version')}, this catpose reads {CHECKPOINT_VERSION}",
        )
    if stage is not None and state.get("stage") != stage:
        raise CorruptFileError(path, f"a {state.get('stage')!r} checkpoint, expected {stage!r}")
    return state
