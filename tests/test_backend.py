"""The backend: libLLVM discovery on fake library folders, variant and thread setup."""

import os
import subprocess
import sys

import pytest

from catpose import backend
from catpose.errors import BackendError


def _touch(folder, name, target=None):
    path = folder / name
    if target is None:
        path.write_bytes(b"")
    else:
        path.symlink_to(target)
    return path


@pytest.fixture()
def libdir(tmp_path):
    _touch(tmp_path, "libLLVM-14.0.6.so.1")
    _touch(tmp_path, "libLLVM-15.so.1")
    return tmp_path


def test_highest_version_is_chosen_and_old_ones_are_not_usable(libdir):
    _touch(libdir, "libLLVM.so.19.1")
    _touch(libdir, "libLLVM-19.so", "libLLVM.so.19.1")
    env = {}
    chosen, ranked = backend.locate_libllvm([str(libdir)], env, loaded="")
    assert chosen.major == 19
    assert [lib.major for lib in ranked] == [19, 15, 14]
    assert backend.ensure_libllvm([str(libdir)], env, loaded="").major == 19
    assert "DRJIT_LIBLLVM_PATH" not in env  # Dr.Jit finds 19 by itself


def test_a_bad_unversioned_default_is_steered_to_a_good_one(libdir):
    _touch(libdir, "libLLVM.so.19.1")
    _touch(libdir, "libLLVM.so", "libLLVM-15.so.1")  # what Dr.Jit would try first
    env = {}
    chosen, _ = backend.locate_libllvm([str(libdir)], env, loaded="")
    assert chosen.major == 15
    lib = backend.ensure_libllvm([str(libdir)], env, loaded="")
    assert lib.major == 19 and env["DRJIT_LIBLLVM_PATH"].endswith("libLLVM.so.19.1")


def test_only_old_versions_raise_with_the_fix(libdir):
    with pytest.raises(BackendError, match="apt-get install -y libllvm19"):
        backend.ensure_libllvm([str(libdir)], {}, loaded="")


def test_explicit_path_is_checked(libdir):
    with pytest.raises(BackendError, match="too old"):
        backend.ensure_libllvm(
            [str(libdir)], {"DRJIT_LIBLLVM_PATH": str(libdir / "libLLVM-15.so.1")}, loaded=""
        )
    with pytest.raises(BackendError, match="does not exist"):
        backend.ensure_libllvm(
            [str(libdir)], {"DRJIT_LIBLLVM_PATH": str(libdir / "nope.so")}, loaded=""
        )


def test_an_old_library_already_loaded_is_reported(libdir):
    with pytest.raises(BackendError, match="already loaded"):
        backend.ensure_libllvm([str(libdir)], {}, loaded=str(libdir / "libLLVM-15.so.1"))


def test_init_selects_llvm_and_sets_consistent_thread_counts():
    import torch

    info = backend.init()
    assert info.variant == "llvm_ad_rgb"
    dr = backend.drjit()
    assert dr.thread_count() == info.threads == torch.get_num_threads()
    assert backend.mitsuba().variant() == "llvm_ad_rgb"
    assert backend.init() is info  # idempotent


def test_bad_variants_raise():
    with pytest.raises(BackendError, match="unknown Mitsuba variant"):
        backend.init("scalar_rgb")
    mi = backend.mitsuba()
    if "cuda_ad_rgb" in mi.variants() and backend.drjit().has_backend(
        backend.drjit().JitBackend.CUDA
    ):
        pytest.skip("a CUDA device is present")
    with pytest.raises(BackendError, match="cuda_ad_rgb"):
        backend.init("cuda_ad_rgb")


def _python(code, **env):
    return subprocess.run(
        [sys.executable, "-W", "error", "-c", code],
        capture_output=True, text=True, env={**os.environ, **env}, timeout=120,
    )  # fmt: skip


def test_import_catpose_is_silent_and_lazy():
    result = _python(
        "import sys, catpose, catpose.geometry, catpose.render, catpose.cli\n"
        "assert 'mitsuba' not in sys.modules and 'drjit' not in sys.modules"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout == "" and result.stderr == ""


def test_thread_count_comes_from_the_environment():
    result = _python(
        "from catpose import backend; import torch\n"
        "info = backend.init(); dr = backend.drjit()\n"
        "print(info.threads, dr.thread_count(), torch.get_num_threads())",
        CATPOSE_THREADS="1",
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["1", "1", "1"]
    assert result.stderr == ""


def test_serial_torch_runs_one_thread_and_restores_the_count_even_on_error():
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with backend.serial_torch():
            assert torch.get_num_threads() == 1
            with backend.serial_torch():  # nested: still one, and the outer count kept
                assert torch.get_num_threads() == 1
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with pytest.raises(KeyError), backend.serial_torch():
            raise KeyError("inside")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
