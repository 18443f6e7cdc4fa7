"""Atomic file writes: write a temporary file in the target folder, then rename."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from catpose.errors import OutputError

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "ensure_directory",
    "remove_stale_temporaries",
]


def ensure_directory(path: str | os.PathLike) -> Path:
    """Create ``path`` (and parents) if missing; raise :class:`OutputError` if impossible."""
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(folder, f"cannot create output folder ({exc.strerror or exc})") from exc
    if not os.access(folder, os.W_OK):
        raise OutputError(folder, "output folder is not writable")
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    Writers that need a file name (image and mesh libraries) write to the yielded
    path. If the block raises, the temporary file is removed and ``path`` is left
    untouched, so a reader never sees a half-written file.

    Args:
        path: Final destination.
        suffix: Suffix of the temporary name (default: that of ``path``, so libraries
            that pick the format from the extension still work).

    Raises:
        OutputError: the folder cannot be created or written, or the disk is full.
    """
    target = Path(path)
    ensure_directory(target.parent if str(target.parent) else ".")
    suffix = target.suffix if suffix is None else suffix
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.stem}.", suffix=f".tmp{suffix}", dir=target.parent
        )
    except OSError as exc:
        raise OutputError(target, f"cannot write ({exc.strerror or exc})") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise OutputError(target, f"cannot write ({exc.strerror or exc})") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (fsynced before the rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files of :func:`atomic_path` left in ``folder`` by a killed run.

    Only names of the form ``.<stem>.<random>.tmp<suffix>`` are touched. Call it before
    a resumed run writes, never while another process writes into the same folder.

    Returns:
        The files removed.
    """
    removed = []
    for path in Path(folder).glob(".*.tmp*"):
        if path.is_file() and ".tmp" in path.name and path.name.count(".") >= 3:
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed
