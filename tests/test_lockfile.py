"""The dependency lock: parsing, freezing the environment (pip as the oracle), drift, and the
committed lock against pyproject.toml."""

import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from catpose.errors import CorruptFileError, MissingFileError
from catpose.lockfile import (
    find_lock,
    lock_drift,
    main,
    normalise_name,
    read_lock,
    write_lock,
)

ROOT = Path(__file__).resolve().parents[1]


def test_read_lock_skips_comments_and_normalises_names(tmp_path):
    lock = tmp_path / "requirements.lock"
    lock.write_text(
        "# header\n\nJinja2==3.1.6  # templating\ntyping_extensions==4.16.0\ntorch==2.13.0+cpu\n"
    )
    assert read_lock(lock) == {
        "jinja2": "3.1.6",
        "typing-extensions": "4.16.0",
        "torch": "2.13.0+cpu",
    }


@pytest.mark.parametrize(
    ("text", "problem"),
    [("numpy>=1.24\n", "line 1 is not 'name==version'"),
     ("scipy==1.0\n-e .\n", "line 2 is not"),
     ("PyYAML==6.0\npyyaml==6.1\n", "line 2 locks pyyaml a second time")],
)  # fmt: skip
def test_a_malformed_lock_names_the_line(tmp_path, text, problem):
    lock = tmp_path / "requirements.lock"
    lock.write_text(text)
    with pytest.raises(CorruptFileError, match=problem) as info:
        read_lock(lock)
    assert str(lock) in str(info.value)
    with pytest.raises(MissingFileError):
        read_lock(tmp_path / "absent.lock")


def test_the_written_lock_is_what_pip_freeze_sees(tmp_path):
    frozen = subprocess.run(
        [sys.executable, "-m", "pip", "freeze", "--all", "--exclude-editable"],
        capture_output=True, text=True, check=True,
    ).stdout  # fmt: skip
    expected = {}
    for line in frozen.splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.split("==")
            expected[normalise_name(name)] = version
    expected.pop("catpose", None)
    locked = read_lock(write_lock(tmp_path / "requirements.lock"))
    assert locked == expected
    assert lock_drift(locked) == []


def test_drift_lists_other_and_missing_versions():
    installed = {"NumPy": "2.4.6", "scipy": "1.17.1", "extra-package": "1.0"}
    locked = {"numpy": "2.4.6", "scipy": "1.10.0", "rtree": "1.4.1"}
    drift = lock_drift(locked, installed)
    assert [(d.package, d.locked, d.installed) for d in drift] == [
        ("rtree", "1.4.1", None),
        ("scipy", "1.10.0", "1.17.1"),
    ]
    assert [d.describe() for d in drift] == [
        "rtree missing (lock 1.4.1)",
        "scipy 1.17.1 (lock 1.10.0)",
    ]


def test_check_command_exit_codes(tmp_path, capsys):
    lock = write_lock(tmp_path / "requirements.lock")
    assert main(["check", str(lock)]) == 0
    lock.write_text(lock.read_text() + "not-a-real-distribution==1.0\n")
    assert main(["check", str(lock)]) == 1
    assert "not-a-real-distribution missing (lock 1.0)" in capsys.readouterr().out
    lock.write_text("numpy\n")
    assert main(["check", str(lock)]) == 2


def test_find_lock_finds_the_checkout_and_nothing_outside_one(tmp_path):
    assert find_lock() == ROOT / "requirements.lock"
    assert find_lock(tmp_path) is None


def _requirements():
    """catpose's declared requirements, extras included (from its installed metadata,
    which pip wrote from pyproject.toml)."""
    return [line.split(";")[0] for line in metadata.requires("catpose")]


def test_the_committed_lock_covers_every_declared_dependency_within_its_range():
    from packaging.requirements import Requirement

    locked = read_lock(ROOT / "requirements.lock")
    for line in _requirements():
        requirement = Requirement(line)
        name = normalise_name(requirement.name)
        assert name in locked, f"{name} is declared in pyproject.toml but not locked"
        assert requirement.specifier.contains(locked[name], prereleases=True), (line, locked[name])
    assert locked["mitsuba"] == "3.9.1" and locked["drjit"] == "1.5.0"
    assert locked["torch"].split("+")[0] == "2.13.0"
    assert {"pip", "setuptools", "wheel"} <= set(locked)  # the build is locked too


def test_the_committed_lock_is_a_constraints_file_pip_accepts(tmp_path):
    # pip's own parser as the oracle (a dry run resolves nothing new: everything is installed)
    mitsuba = metadata.version("mitsuba")
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--dry-run", "--no-deps", "--no-index",
         "-c", str(ROOT / "requirements.lock"), f"mitsuba=={mitsuba}"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
