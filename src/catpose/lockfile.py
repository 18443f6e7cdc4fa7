"""The dependency lock: the exact versions ``make test`` passed with, and drift from it.

``requirements.lock`` (repository root) is a pip constraints file of ``name==version``
lines, one per distribution of the environment the suite passed in (catpose itself
excluded). ``make setup`` installs through it, so a fresh clone gets the versions that
were tested, whatever has been released since; ``make lock`` rewrites it from ``.venv``
(or ``LOCK_VENV``) with this module::

    python -m catpose.lockfile write requirements.lock   # freeze the running environment
    python -m catpose.lockfile check requirements.lock   # list drift; exit 1 if any

``catpose doctor`` warns about drift with :func:`lock_drift`.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import date
from pathlib import Path

from catpose.errors import CorruptFileError, MissingFileError
from catpose.io.atomic import atomic_write_text

__all__ = [
    "LOCK_NAME",
    "LockDrift",
    "normalise_name",
    "read_lock",
    "installed_versions",
    "lock_drift",
    "find_lock",
    "format_lock",
    "write_lock",
    "main",
]

LOCK_NAME = "requirements.lock"
"""File name of the lock at the repository root."""

_EXCLUDED = ("catpose",)
_LINE = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)$")


def normalise_name(name: str) -> str:
    """A distribution name as PEP 503 compares them (``Jinja2`` -> ``jinja2``, ``a_b`` -> ``a-b``)."""
    return re.sub(r"[-_.]+", "-", name).lower()


@dataclass(frozen=True)
class LockDrift:
    """A locked distribution whose installed version differs.

    Attributes:
        package: Normalised distribution name.
        locked: The version in the lock.
        installed: The installed version, or ``None`` when it is not installed.
    """

    package: str
    locked: str
    installed: str | None

    def describe(self) -> str:
        """``"manifold3d 4.0.0 (lock 3.5.5)"`` or ``"rtree missing (lock 1.4.1)"``."""
        return f"{self.package} {self.installed or 'missing'} (lock {self.locked})"


def read_lock(path: str | os.PathLike) -> dict[str, str]:
    """Read a lock file: ``{normalised name: version}``.

    Blank lines and ``#`` comments are skipped; every other line must be
    ``name==version``.

    Raises:
        MissingFileError: the file does not exist.
        CorruptFileError: a line is not ``name==version``, or a package appears twice.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path)
    locked: dict[str, str] = {}
    for number, raw in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        match = _LINE.match(line)
        if match is None:
            raise CorruptFileError(path, f"line {number} is not 'name==version': {raw.strip()!r}")
        name = normalise_name(match.group(1))
        if name in locked:
            raise CorruptFileError(path, f"line {number} locks {name} a second time")
        locked[name] = match.group(2)
    return locked


def installed_versions() -> dict[str, str]:
    """``{normalised name: version}`` of every distribution the running Python sees."""
    from importlib import metadata

    versions: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:  # broken installs can leave a nameless .dist-info behind
            versions.setdefault(normalise_name(name), dist.version)
    return versions


def lock_drift(
    locked: Mapping[str, str], installed: Mapping[str, str] | None = None
) -> list[LockDrift]:
    """The locked distributions that are missing or at another version, sorted by name.

    Args:
        locked: ``{name: version}`` as :func:`read_lock` returns it.
        installed: ``{name: version}`` (default: :func:`installed_versions`). Names are
            normalised on both sides. Installed packages the lock does not name are no drift.
    """
    have = {
        normalise_name(k): v
        for k, v in (installed_versions() if installed is None else installed).items()
    }
    drift = []
    for name, version in sorted((normalise_name(k), v) for k, v in locked.items()):
        if have.get(name) != version:
            drift.append(LockDrift(name, version, have.get(name)))
    return drift


def find_lock(start: str | os.PathLike | None = None) -> Path | None:
    """The lock of the catpose checkout this code runs from, or ``None``.

    Looks in ``start`` and its parents (default: this file's folder) for a folder holding
    both ``requirements.lock`` and ``pyproject.toml``: an editable install or a source
    tree. A wheel installed into site-packages has no lock.
    """
    folder = Path(start if start is not None else __file__).resolve()
    for candidate in (folder, *folder.parents):
        if (candidate / LOCK_NAME).is_file() and (candidate / "pyproject.toml").is_file():
            return candidate / LOCK_NAME
    return None


def format_lock(versions: Mapping[str, str], exclude: tuple[str, ...] = _EXCLUDED) -> str:
    """The text of a lock for ``versions`` (sorted, with a header saying how to regenerate)."""
    skip = {normalise_name(name) for name in exclude}
    lines = [
        "# catpose dependency lock: the exact versions `make test` passed with.",
        "# `make setup` installs through it (pip -c); `make lock` regenerates it from .venv.",
        f"# Written {date.today().isoformat()} by Python {platform.python_version()} "
        f"on {platform.system()} {platform.machine()}.",
    ]
    normalised = {normalise_name(name): version for name, version in versions.items()}
    lines += [f"{name}=={normalised[name]}" for name in sorted(normalised) if name not in skip]
    return "\n".join(lines) + "\n"


def write_lock(path: str | os.PathLike, versions: Mapping[str, str] | None = None) -> Path:
    """Write the lock of ``versions`` (default: the running environment) atomically."""
    path = Path(path)
    atomic_write_text(path, format_lock(installed_versions() if versions is None else versions))
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m catpose.lockfile write|check PATH``."""
    parser = argparse.ArgumentParser(
        prog="python -m catpose.lockfile",
        description=(
            "Write the dependency lock from the running environment, or check the running "
            "environment against it (exit code 1 on drift, 2 on a bad lock file)."
        ),
    )
    parser.add_argument("action", choices=("write", "check"))
    parser.add_argument(
        "path", nargs="?", default=LOCK_NAME, help=f"lock file (default {LOCK_NAME})"
    )
    args = parser.parse_args(argv)
    if args.action == "write":
        path = write_lock(args.path)
        print(f"wrote {path} ({len(read_lock(path))} packages)")
        return 0
    try:
        drift = lock_drift(read_lock(args.path))
    except (MissingFileError, CorruptFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for item in drift:
        print(item.describe())
    print(f"{len(drift)} package(s) differ from {args.path}" if drift else f"matches {args.path}")
    return 1 if drift else 0


if __name__ == "__main__":  # pragma: no cover - exercised through the CLI tests
    sys.exit(main())
