"""The one place that loads Mitsuba 3 and Dr.Jit.

Everything in catpose that renders goes through this module: it finds a usable
libLLVM *before* Dr.Jit is imported (Dr.Jit refuses LLVM 14 and LLVM 15 aborts the
whole process on NaN-propagating min/max), selects the Mitsuba variant and sets
Dr.Jit's and torch's thread counts before the first scene is built.

Nothing is imported at ``import catpose`` time; the first call to :func:`init`,
:func:`mitsuba` or :func:`drjit` does the work. Settings come from the arguments of
:func:`init`, else from the environment:

* ``CATPOSE_VARIANT``: ``llvm_ad_rgb`` (default), ``cuda_ad_rgb`` or ``auto``
  (CUDA when a GPU and the CUDA variant are available, LLVM otherwise).
* ``CATPOSE_THREADS``: worker threads for Dr.Jit and torch (default: the CPUs this
  process may run on).
* ``DRJIT_LIBLLVM_PATH``: the libLLVM Dr.Jit should load (Dr.Jit's own variable).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from catpose.errors import BackendError

__all__ = [
    "BackendInfo",
    "LibLLVM",
    "MIN_LIBLLVM_MAJOR",
    "DEFAULT_VARIANT",
    "locate_libllvm",
    "ensure_libllvm",
    "init",
    "info",
    "mitsuba",
    "drjit",
    "is_cuda",
    "serial_torch",
]

MIN_LIBLLVM_MAJOR = 16
"""Oldest libLLVM major version Dr.Jit 1.5 works with here (19 is the tested one)."""

DEFAULT_VARIANT = "llvm_ad_rgb"
_SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
_INSTALL_HINT = (
    "install libLLVM 19 (Debian/Ubuntu: `sudo apt-get install -y libllvm19`, or run "
    "`make setup` as root) or set DRJIT_LIBLLVM_PATH to a libLLVM.so of version "
    f"{MIN_LIBLLVM_MAJOR} or newer"
)
_VERSION_PATTERN = re.compile(r"libLLVM(?:-(\d+)|\.so\.(\d+))")


@dataclass(frozen=True)
class LibLLVM:
    """A libLLVM shared object and its major version (``None`` when unknown)."""

    path: str
    major: int | None

    @property
    def usable(self) -> bool:
        return self.major is not None and self.major >= MIN_LIBLLVM_MAJOR


@dataclass(frozen=True)
class BackendInfo:
    """What :func:`init` selected."""

    variant: str
    threads: int
    libllvm: LibLLVM | None
    mitsuba_version: str
    drjit_version: str


_lock = threading.Lock()
_info: BackendInfo | None = None


def _libllvm_major(path: str) -> int | None:
    """Major version of a libLLVM file, from its own name or the name it links to."""
    for name in (os.path.basename(path), os.path.basename(os.path.realpath(path))):
        match = _VERSION_PATTERN.search(name)
        if match:
            return int(match.group(1) or match.group(2))
    return None


def _default_search_dirs() -> list[str]:
    machine = os.uname().machine
    return [f"/usr/lib/{machine}-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib"]


def _loaded_libllvm() -> str | None:
    """Path of a libLLVM already mapped into this process, if any."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return None
    for line in maps.splitlines():
        fields = line.split()
        if fields and "/libLLVM" in fields[-1]:
            return fields[-1]
    return None


def locate_libllvm(
    search_dirs: list[str] | None = None,
    environ: dict[str, str] | None = None,
    loaded: str | None = None,
) -> tuple[LibLLVM | None, list[LibLLVM]]:
    """Find the libLLVM Dr.Jit would load, and every candidate on the system.

    Dr.Jit's order: an already loaded libLLVM, else ``DRJIT_LIBLLVM_PATH``, else
    ``libLLVM.so`` on the library path, else the highest-versioned
    ``libLLVM*.so*`` in the system library folder.

    Args:
        search_dirs: Folders to look in (default: the system library folders).
        environ: Environment to read ``DRJIT_LIBLLVM_PATH`` from (default ``os.environ``).
        loaded: Path of an already loaded libLLVM, ``""`` for none (default: read
            ``/proc/self/maps``).

    Returns:
        ``(chosen, candidates)``: the library Dr.Jit would pick (``None`` if none) and
        all versioned candidates found, highest version first.
    """
    environ = os.environ if environ is None else environ
    dirs = _default_search_dirs() if search_dirs is None else search_dirs
    candidates: dict[str, LibLLVM] = {}
    unversioned: LibLLVM | None = None
    for folder in dirs:
        if not os.path.isdir(folder):
            continue
        for entry in sorted(os.listdir(folder)):
            if not entry.startswith("libLLVM") or ".so" not in entry:
                continue
            path = os.path.join(folder, entry)
            if not os.path.exists(path):
                continue
            lib = LibLLVM(path, _libllvm_major(path))
            if entry == "libLLVM.so" and unversioned is None:
                unversioned = lib
            real = os.path.realpath(path)
            if lib.major is not None and real not in candidates:
                candidates[real] = lib
    ranked = sorted(candidates.values(), key=lambda lib: lib.major or 0, reverse=True)

    loaded = _loaded_libllvm() if loaded is None else loaded
    if loaded:
        return LibLLVM(loaded, _libllvm_major(loaded)), ranked
    explicit = environ.get("DRJIT_LIBLLVM_PATH")
    if explicit:
        return LibLLVM(explicit, _libllvm_major(explicit)), ranked
    if unversioned is not None:
        return unversioned, ranked
    return (ranked[0] if ranked else None), ranked


def ensure_libllvm(
    search_dirs: list[str] | None = None,
    environ: dict[str, str] | None = None,
    loaded: str | None = None,
) -> LibLLVM:
    """Make sure Dr.Jit will load a usable libLLVM, steering it there if needed.

    When Dr.Jit's own choice would be too old but a usable one is installed, sets
    ``DRJIT_LIBLLVM_PATH`` (in ``environ``) to the newest usable one.

    Returns:
        The libLLVM Dr.Jit will load.

    Raises:
        BackendError: none usable is installed, ``DRJIT_LIBLLVM_PATH`` names a missing
            or too-old library, or a too-old one is already loaded into the process.
    """
    environ = os.environ if environ is None else environ
    loaded = _loaded_libllvm() or "" if loaded is None else loaded
    chosen, ranked = locate_libllvm(search_dirs, environ, loaded)
    explicit = environ.get("DRJIT_LIBLLVM_PATH")
    if loaded:
        if chosen.usable or chosen.major is None:
            return chosen
        raise BackendError(
            f"libLLVM {chosen.major} ({chosen.path}) is already loaded into this process and "
            f"Dr.Jit cannot use it; import catpose's backend before the library that loads "
            f"it, or {_INSTALL_HINT}"
        )
    if explicit:
        if not os.path.exists(explicit):
            raise BackendError(f"DRJIT_LIBLLVM_PATH={explicit} does not exist; {_INSTALL_HINT}")
        if chosen.usable or chosen.major is None:  # an unversioned name: trust the user
            return chosen
        raise BackendError(
            f"DRJIT_LIBLLVM_PATH={explicit} is libLLVM {chosen.major}, too old for Dr.Jit "
            f"(needs >= {MIN_LIBLLVM_MAJOR}); {_INSTALL_HINT}"
        )
    if chosen is not None and chosen.usable:
        return chosen
    usable = [lib for lib in ranked if lib.usable]
    if usable:
        environ["DRJIT_LIBLLVM_PATH"] = usable[0].path
        return usable[0]
    found = ", ".join(f"{lib.path} ({lib.major})" for lib in ranked) or "none"
    raise BackendError(
        f"no usable libLLVM for Dr.Jit's LLVM backend (found: {found}; LLVM 14 is refused "
        f"and 15 crashes); {_INSTALL_HINT}"
    )


def _default_threads() -> int:
    value = os.environ.get("CATPOSE_THREADS")
    if value:
        try:
            threads = int(value)
        except ValueError:
            raise BackendError(f"CATPOSE_THREADS={value!r} is not an integer") from None
        if threads < 1:
            raise BackendError(f"CATPOSE_THREADS={value!r} must be at least 1")
        return threads
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _cuda_available(mi: ModuleType, dr: ModuleType) -> bool:
    if "cuda_ad_rgb" not in mi.variants():
        return False
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any failure means "no CUDA"
        return False


def init(variant: str | None = None, threads: int | None = None) -> BackendInfo:
    """Load Mitsuba and Dr.Jit, select the variant and set thread counts (idempotent).

    Args:
        variant: ``"llvm_ad_rgb"``, ``"cuda_ad_rgb"`` or ``"auto"``; default
            ``$CATPOSE_VARIANT`` or ``"llvm_ad_rgb"``.
        threads: Worker threads for Dr.Jit and torch; default ``$CATPOSE_THREADS`` or
            the number of CPUs available to the process. Only honoured on the first call.

    Returns:
        What was selected.

    Raises:
        BackendError: libLLVM is unusable, Mitsuba/Dr.Jit are not installed, the
            variant is unknown or unavailable, or a different variant was already
            selected in this process.
    """
    global _info
    requested = variant or os.environ.get("CATPOSE_VARIANT") or DEFAULT_VARIANT
    if requested not in (*_SUPPORTED_VARIANTS, "auto"):
        raise BackendError(
            f"unknown Mitsuba variant {requested!r}; choose one of "
            f"{', '.join((*_SUPPORTED_VARIANTS, 'auto'))}"
        )
    with _lock:
        if _info is not None:
            if requested not in ("auto", _info.variant):
                raise BackendError(
                    f"the Mitsuba variant is already {_info.variant!r} in this process; "
                    f"cannot switch to {requested!r} (start a new process)"
                )
            return _info
        libllvm = None
        if requested != "cuda_ad_rgb":
            libllvm = ensure_libllvm()
        try:
            import drjit as dr
            import mitsuba as mi
        except ImportError as exc:  # pragma: no cover - broken installation
            raise BackendError(
                f"cannot import Mitsuba/Dr.Jit ({exc}); run `make setup` "
                f"(needs mitsuba==3.9.1, drjit==1.5.0)"
            ) from exc
        chosen = requested
        if requested == "auto":
            chosen = "cuda_ad_rgb" if _cuda_available(mi, dr) else "llvm_ad_rgb"
        elif requested == "cuda_ad_rgb" and not _cuda_available(mi, dr):
            raise BackendError(
                "Mitsuba variant 'cuda_ad_rgb' was requested but no CUDA GPU/driver is "
                "available to Dr.Jit; use 'llvm_ad_rgb' or 'auto'"
            )
        if chosen == "llvm_ad_rgb" and libllvm is None:
            libllvm = ensure_libllvm()
        count = threads if threads is not None else _default_threads()
        if count < 1:
            raise BackendError(f"threads must be at least 1, got {count}")
        dr.set_thread_count(count)  # before any scene is built: Embree fixes its pool then
        mi.set_variant(chosen)
        import torch

        torch.set_num_threads(count)
        _info = BackendInfo(
            variant=chosen,
            threads=count,
            libllvm=libllvm,
            mitsuba_version=mi.__version__,
            drjit_version=dr.__version__,
        )
        return _info


def info() -> BackendInfo | None:
    """What :func:`init` selected, or ``None`` before the backend was loaded."""
    return _info


def mitsuba() -> ModuleType:
    """The ``mitsuba`` module with catpose's variant selected."""
    init()
    return sys.modules["mitsuba"]


def drjit() -> ModuleType:
    """The ``drjit`` module, configured by :func:`init`."""
    init()
    return sys.modules["drjit"]


def is_cuda() -> bool:
    """Whether the selected variant runs on the GPU."""
    return init().variant.startswith("cuda")


@contextlib.contextmanager
def serial_torch() -> Iterator[None]:
    """Run torch single-threaded inside the block (its thread count restored after).

    For code that alternates short torch operations with Dr.Jit kernels. After a
    parallel region, torch's OpenMP workers spin-wait for the next one; on a machine
    with as many threads as cores they then hold the cores the next Dr.Jit kernel's
    workers need (and Dr.Jit's the cores torch's next region needs). Measured on 2
    cores: a 640x480 fwd+bwd render of a 2.9k-face mesh took 1.5x as long with torch at
    2 threads as inside this block, while the operations in between are too small to
    gain from a second thread. (A passive OpenMP wait policy for the whole process
    fixes the render too, but slows training's networks by ~30 %.)

    The setting is process-wide: torch work in other Python threads during the block
    also runs on one thread.
    """
    import torch

    count = torch.get_num_threads()
    if count == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(count)
