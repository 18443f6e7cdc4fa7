"""``scripts/ensure-libllvm.sh`` (run by ``make setup``) on fake library folders."""

import os
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "ensure-libllvm.sh"


def _run(libdir, **env):
    base = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    full = {**base, "CATPOSE_LIBLLVM_DIRS": str(libdir), "CATPOSE_NO_APT": "1", **env}
    return subprocess.run(
        ["bash", str(SCRIPT)], capture_output=True, text=True, env=full, timeout=30
    )


def test_accepts_libllvm_19_in_debian_naming(tmp_path):
    (tmp_path / "libLLVM-14.0.6.so.1").write_bytes(b"")
    (tmp_path / "libLLVM.so.19.1").write_bytes(b"")
    (tmp_path / "libLLVM-19.so").symlink_to("libLLVM.so.19.1")
    result = _run(tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""


def test_rejects_only_14_and_15_and_says_what_to_install(tmp_path):
    (tmp_path / "libLLVM-14.0.6.so.1").write_bytes(b"")
    (tmp_path / "libLLVM-15.so.1").write_bytes(b"")
    result = _run(tmp_path)
    assert result.returncode == 1
    assert "apt-get install -y libllvm19" in result.stderr


def test_a_missing_explicit_path_is_an_error(tmp_path):
    result = _run(tmp_path, DRJIT_LIBLLVM_PATH=str(tmp_path / "nope.so"))
    assert result.returncode == 1 and "does not exist" in result.stderr
