"""Paths named inside dataset files: they must stay inside the dataset root."""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath, PureWindowsPath

from catpose.errors import CorruptFileError

__all__ = ["resolve_inside", "check_plain_name"]


def resolve_inside(root: str | os.PathLike, name: object, source: str | os.PathLike) -> Path:
    """The file a dataset file names by ``name``, which must be relative and inside ``root``.

    A ground-truth file that names ``../../etc/passwd`` or ``/home/x/model.obj`` cannot
    make catpose read outside the dataset: absolute paths, ``..`` components that leave
    ``root`` and symbolic links that point out of it are refused.

    Args:
        root: The dataset root the name is relative to.
        name: The path as read from the file (must be a non-empty string).
        source: The file that named it (for the error message).

    Returns:
        ``root / name``, with ``..`` resolved.

    Raises:
        CorruptFileError: ``name`` is not a string, is empty or absolute, or leaves ``root``.
    """
    if not isinstance(name, str) or not name.strip():
        raise CorruptFileError(source, f"expected a relative file path, got {name!r}")
    if (
        PurePosixPath(name).is_absolute()
        or PureWindowsPath(name).is_absolute()
        or PureWindowsPath(name).drive
        or "\x00" in name
    ):
        raise CorruptFileError(source, f"path {name!r} must be relative to the dataset folder")
    base = Path(root).resolve()
    target = (base / name).resolve()
    if target != base and base not in target.parents:
        raise CorruptFileError(source, f"path {name!r} leaves the dataset folder {base}")
    return target


def check_plain_name(name: object, source: str | os.PathLike) -> str:
    """``name`` itself when it is a plain file-name stem (no folder part, no ``..``).

    Raises:
        CorruptFileError: it holds a path separator, is ``.``/``..`` or empty.
    """
    if (
        not isinstance(name, str)
        or not name
        or name in (".", "..")
        or any(sep in name for sep in ("/", "\\", "\x00"))
    ):
        raise CorruptFileError(source, f"{name!r} is not a plain model name (no folders allowed)")
    return name
