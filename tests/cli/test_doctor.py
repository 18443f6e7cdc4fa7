"""`catpose doctor`: a healthy installation passes every check; a broken one names the fix."""

import json
import os
import re
import subprocess
import sys
from importlib import metadata

import numpy as np

from catpose.cli import main
from catpose.errors import BackendError

CHECKS = ["torch", "versions", "lock", "libllvm", "variant", "render", "gradient"]


def _analytic_tx_gradient():
    """d/dtx of sum W(u) * coverage * z for the doctor's quad, worked by hand: both vertical
    edges (columns 19 and 44, 17 rows high) move by fx * tx / z pixels at z = 1."""
    fx = 110.0

    def w(u):
        return 1.0 + 0.03 * u + 0.5 * np.sin(u / 7.0)

    return fx * 17.0 * (w(44.0) - w(19.0))


def test_a_healthy_installation_passes_every_check_and_exits_0(tmp_path):
    from catpose.lockfile import write_lock

    lock = write_lock(tmp_path / "requirements.lock")  # this environment, whatever it holds
    env = {**os.environ, "CATPOSE_THREADS": "1", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "catpose.cli", "doctor", "--json", "--lock", str(lock)],
        env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["healthy"] is True
    assert [c["name"] for c in report["checks"]] == CHECKS
    assert all(c["status"] == "ok" and not c["fix"] for c in report["checks"])
    details = {c["name"]: c["detail"] for c in report["checks"]}
    assert "mitsuba 3.9.1" in details["versions"] and "drjit 1.5.0" in details["versions"]
    assert "llvm_ad_rgb" in details["variant"]
    found = re.search(r"rendered ([-\d.e+]+), finite difference ([-\d.e+]+)", details["gradient"])
    rendered, finite_difference = float(found.group(1)), float(found.group(2))
    analytic = _analytic_tx_gradient()
    assert abs(rendered - analytic) < 0.03 * analytic
    assert abs(finite_difference - analytic) < 0.03 * analytic


def test_a_broken_backend_fails_with_the_fix_and_exit_code_1(monkeypatch, capsys):
    import catpose.backend as backend

    def no_llvm(*args, **kwargs):
        raise BackendError(
            "no usable libLLVM for Dr.Jit's LLVM backend (found: libLLVM-14.so (14)); "
            "install libLLVM 19 (`sudo apt-get install -y libllvm19`)"
        )

    real_version = metadata.version
    monkeypatch.setattr(backend, "ensure_libllvm", no_llvm)
    monkeypatch.setattr(
        metadata, "version", lambda name: "3.10.0" if name == "mitsuba" else real_version(name)
    )
    assert main(["doctor"]) == 1
    out = capsys.readouterr().out
    lines = {
        line.split()[1]: line
        for line in out.splitlines()
        if line[:4].strip() in ("OK", "FAIL", "SKIP")
    }
    assert lines["torch"].startswith("OK")
    assert lines["versions"].startswith("FAIL") and "mitsuba 3.10.0" in lines["versions"]
    assert "pip install mitsuba==3.9.1" in out
    assert lines["libllvm"].startswith("FAIL")
    assert "fix: install libLLVM 19 (`sudo apt-get install -y libllvm19`)" in out
    for name in ("variant", "render", "gradient"):
        assert lines[name].startswith("SKIP")
    assert "NOT healthy" in out


def test_the_json_report_of_a_broken_backend(monkeypatch, capsys):
    import catpose.cli.doctor as doctor

    monkeypatch.setattr(
        doctor, "_libllvm", lambda: doctor.Check("libllvm", "fail", "LLVM 15", "install 19")
    )
    assert main(["doctor", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert report["healthy"] is False and statuses["libllvm"] == "fail"
    assert statuses["render"] == statuses["gradient"] == "skip"


def test_drift_from_the_lock_is_a_warning_naming_each_package(tmp_path, monkeypatch, capsys):
    import catpose.cli.doctor as doctor

    for name in ("_render", "_gradient"):  # covered by the healthy test; not needed here
        monkeypatch.setattr(doctor, name, lambda: doctor.Check("stub", "ok", "not run"))
    numpy_version = metadata.version("numpy")  # the oracle: what importlib sees installed
    lock = tmp_path / "requirements.lock"
    lock.write_text(f"numpy=={numpy_version}\nscipy==0.1.0\nnot-installed-anywhere==1.0\n")
    assert main(["doctor", "--lock", str(lock)]) == 0  # a warning, not a failure
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if line.split()[:2] == ["WARN", "lock"])
    assert "2 of 3 packages differ" in line
    assert f"scipy {metadata.version('scipy')} (lock 0.1.0)" in line
    assert "not-installed-anywhere missing (lock 1.0)" in line and "numpy" not in line
    assert "make setup" in out and "healthy, with warnings" in out

    lock.write_text(f"numpy=={numpy_version}\n")
    assert main(["doctor", "--json", "--lock", str(lock)]) == 0
    report = json.loads(capsys.readouterr().out)
    check = next(c for c in report["checks"] if c["name"] == "lock")
    assert check["status"] == "ok" and "all 1 packages" in check["detail"]


def test_a_missing_or_broken_lock(tmp_path, monkeypatch, capsys):
    import catpose.cli.doctor as doctor

    assert main(["doctor", "--lock", str(tmp_path / "nope.lock")]) == 2
    err = capsys.readouterr().err
    assert "nope.lock" in err and len(err.strip().splitlines()) == 1
    broken = tmp_path / "broken.lock"
    broken.write_text("numpy>=1\n")
    check = doctor._lock(broken)
    assert check.status == "warn" and "line 1" in check.detail and "make lock" in check.fix
    monkeypatch.setattr("catpose.lockfile.find_lock", lambda start=None: None)
    assert doctor._lock(None).status == "skip"
