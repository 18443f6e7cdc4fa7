"""Exception types raised by catpose.

Every error catpose raises on purpose derives from :class:`CatposeError`, so callers
(and the CLI, which turns them into one line on stderr and exit code 2) can catch
them all at once. Errors caused by bad arguments also derive from ``ValueError``;
errors about files carry the offending ``path``.
"""

from __future__ import annotations

import os

__all__ = [
    "CatposeError",
    "InputError",
    "DegenerateInputError",
    "ConfigError",
    "UnknownCategoryError",
    "FileError",
    "MissingFileError",
    "CorruptFileError",
    "OutputError",
    "BackendError",
]


class CatposeError(Exception):
    """Base class of every error raised by catpose on purpose."""


class InputError(CatposeError, ValueError):
    """An argument has the wrong shape, dtype, range or value."""


class DegenerateInputError(InputError):
    """The input is well-formed but geometrically degenerate (e.g. collinear points)."""


class ConfigError(InputError):
    """A configuration file or override has an unknown key or a value of the wrong type."""


class UnknownCategoryError(InputError):
    """A category name or id that catpose does not know."""


class FileError(CatposeError):
    """A problem with a file; ``path`` names it.

    Args:
        path: The file concerned.
        problem: What is wrong with it, in a few words.
    """

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __reduce__(self):  # pickled by its arguments (e.g. from a worker process)
        return (self.__class__, (self.path, self.problem))


class MissingFileError(FileError, FileNotFoundError):
    """A file or folder that should exist does not."""

    def __init__(self, path: str | os.PathLike, problem: str = "no such file or directory"):
        super().__init__(path, problem)


class CorruptFileError(FileError, ValueError):
    """A file exists but cannot be read as the format it claims to be."""


class OutputError(FileError):
    """An output could not be written (read-only folder, disk full, ...)."""


class BackendError(CatposeError, RuntimeError):
    """The rendering backend (Mitsuba / Dr.Jit / libLLVM) is missing or unusable.

    The message always says what to install or set to fix it.
    """
