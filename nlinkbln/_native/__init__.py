"""The optional compiled shim around Pinocchio's C++ dynamics (ABA, RNEA, Coriolis, gravity).

The package's kernels are compiled (numba), Pinocchio's algorithms are compiled (C++), but a
Python loop between them pays for every crossing: a stage of the paper arm's model-based law
makes five Python calls (kernel, RNEA, Coriolis, finish, ABA), each a few microseconds of
argument conversion. The shim (``pinshim.cpp`` beside this file) exposes those four Pinocchio
algorithms as C functions, so one compiled call runs a whole stage
(:func:`nlinkbln._native_stage.native_stage`): the law's kernels, the terms, the plant's ABA.

It is built by ``nlinkbln native`` (or :func:`build`) with the machine's C++ compiler against the
headers the ``pin`` wheel ships and Eigen's (the ``cmeel-eigen`` wheel): about two minutes and
4 GB of memory, once, into a cache folder keyed by the source, Pinocchio's prefix and version
and the compiler. Until it is built, runs take the Python path (same numbers, slower); ``nlinkbln reproduce`` and ``nlinkbln bench`` say so. A model crosses as Pinocchio's own serialization, so
the C++ model is the Python one; :func:`handle` checks that both give the same ABA before a
run uses it.

``NLINKBLN_NATIVE`` chooses: ``auto`` (default: use it when built), ``1`` (build it now if
needed, and fail if it cannot be built or loaded), ``0`` (never use it). ``NLINKBLN_CACHE``
moves the cache folder (default ``~/.cache/nlinkbln``).
"""

from __future__ import annotations

import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import weakref
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ConfigurationError

__all__ = ["NativeLibrary", "build", "handle", "library", "mode", "status"]

SOURCE = Path(__file__).with_name("pinshim.cpp")
DEFINES = (
    "BOOST_MPL_LIMIT_LIST_SIZE=30",
    "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
    "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
    "BOOST_FUSION_INVOKE_MAX_ARITY=12",
    "NDEBUG",
)  # the pin wheel's CMake config (pinocchio_headers' interface definitions), and no asserts
FUNCTIONS = ("nb_aba", "nb_rnea", "nb_coriolis", "nb_gravity")


def mode() -> str:
    """``NLINKBLN_NATIVE``: "auto" (default), "1" or "0".

    Raises:
        ConfigurationError: any other value.
    """
    value = os.environ.get("NLINKBLN_NATIVE", "auto").strip().lower() or "auto"
    if value not in ("auto", "0", "1"):
        raise ConfigurationError(
            f"NLINKBLN_NATIVE={value!r}; expected auto, 1 (use the compiled Pinocchio shim, build it now) "
            "or 0 (never use it)"
        )
    return value


def _prefix() -> Path | None:
    """The folder holding Pinocchio's headers (``include/pinocchio``) and libraries: the pin wheel's prefix."""
    import pinocchio

    for parent in Path(pinocchio.__file__).resolve().parents:
        if (parent / "include" / "pinocchio" / "multibody.hpp").is_file():
            return parent
    return None


def _eigen(prefix: Path) -> Path | None:
    for cand in (prefix / "include" / "eigen3", Path("/usr/include/eigen3"), Path("/usr/local/include/eigen3")):
        if (cand / "Eigen" / "Core").is_file():
            return cand
    return None


def _compiler() -> str | None:
    return os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")


def _command(out: Path) -> list[str] | str:
    """The compiler's command line, or why there is none (a string)."""
    prefix = _prefix()
    if prefix is None:
        return "the pin wheel's C++ headers (include/pinocchio) were not found"
    eigen = _eigen(prefix)
    if eigen is None:
        return "Eigen's headers were not found (pip install cmeel-eigen)"
    cxx = _compiler()
    if cxx is None:
        return "no C++ compiler (g++, c++ or clang++; or set CXX)"
    lib = prefix / "lib"
    return [
        cxx, "-O2", "-std=c++17", "-shared", "-fPIC", *(f"-D{d}" for d in DEFINES),
        f"-I{prefix / 'include'}", f"-I{eigen}", str(SOURCE), "-o", str(out),
        f"-L{lib}", "-lboost_serialization", f"-Wl,-rpath,{lib}",
    ]  # fmt: skip


def _cache_dir() -> Path:
    root = os.environ.get("NLINKBLN_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "nlinkbln"
    )
    import pinocchio

    cmd = _command(Path("out"))
    key = hashlib.sha1(
        SOURCE.read_bytes() + pinocchio.__version__.encode() + repr(cmd).encode() + sys.version.encode()
    ).hexdigest()[:16]
    return Path(root) / "native" / key


def library_path() -> Path:
    """Where the shim is (or will be) for this source, Pinocchio and compiler."""
    return _cache_dir() / "libnlinkbln_pin.so"


def build(*, quiet: bool = False) -> Path:
    """Compile the shim now (if it is not there) and return its path; one build at a time (a lock).

    Raises:
        ConfigurationError: no compiler or headers, or the compiler failed (its first error line).
    """
    path = library_path()
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / "build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a build in another process: wait for it
        if path.is_file():
            return path
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        cmd = _command(tmp)
        if isinstance(cmd, str):
            (path.parent / "failed.txt").write_text(cmd + "\n")
            raise ConfigurationError(f"cannot build the compiled Pinocchio shim: {cmd}; or set NLINKBLN_NATIVE=0")
        if not quiet:
            print("nlinkbln: compiling the Pinocchio shim (once per machine, about 2 minutes)", file=sys.stderr)
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            (path.parent / "failed.txt").write_text(proc.stderr)
            first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[:300])
            raise ConfigurationError(
                f"the compiler failed on {SOURCE.name}: {first.strip()[:300]} (full log: "
                f"{path.parent / 'failed.txt'}); set NLINKBLN_NATIVE=0 to use the Python path"
            )
        os.replace(tmp, path)
        (path.parent / "failed.txt").unlink(missing_ok=True)
    return path


class NativeLibrary:
    """The loaded shim: its ctypes functions and the C addresses the kernels call."""

    def __init__(self, path: Path) -> None:
        lib = self.lib = ctypes.CDLL(str(path))
        if lib.nb_abi() != 1:
            raise ConfigurationError(f"{path} is a shim of another interface; delete it to rebuild")
        lib.nb_model_new.restype = ctypes.c_void_p
        lib.nb_model_new.argtypes = [ctypes.c_char_p, ctypes.c_long]
        lib.nb_model_free.argtypes = [ctypes.c_void_p]
        lib.nb_aba.argtypes = [ctypes.c_void_p] + [ctypes.c_void_p] * 4
        lib.nb_aba_seconds.restype = ctypes.c_double
        lib.nb_aba_seconds.argtypes = [ctypes.c_void_p] * 5 + [ctypes.c_long]
        self.path = path
        #: int64 addresses of nb_aba, nb_rnea, nb_coriolis, nb_gravity (the kernels' ``fns``)
        self.addresses = np.array([ctypes.cast(getattr(lib, f), ctypes.c_void_p).value for f in FUNCTIONS], np.int64)

    def aba_seconds(self, handle: int, q: np.ndarray, v: np.ndarray, tau: np.ndarray, repeats: int) -> float:
        """Seconds per call of the shim's ABA at (q, v, tau), timed over ``repeats`` calls in C++."""
        out = np.zeros(v.shape[0])
        q, v, tau = (np.ascontiguousarray(a, dtype=np.float64) for a in (q, v, tau))
        return float(
            self.lib.nb_aba_seconds(handle, q.ctypes.data, v.ctypes.data, tau.ctypes.data, out.ctypes.data, repeats)
        )


_LIB: list[Any] = []  # [NativeLibrary or None] once decided in this process


def library() -> NativeLibrary | None:
    """The shim, loaded (None when :func:`mode` is "0", or with "auto" while it is not built).

    Raises:
        ConfigurationError: ``NLINKBLN_NATIVE=1`` and it cannot be built or loaded.
    """
    m = mode()
    if m == "0":
        return None
    if _LIB:
        return _LIB[0]
    path = library_path()
    if not path.is_file():
        if m == "auto":
            return None
        build()
    try:
        _LIB.append(NativeLibrary(path))
    except OSError as exc:
        if m == "1":
            raise ConfigurationError(f"cannot load the compiled Pinocchio shim {path}: {exc}") from None
        _LIB.append(None)
    return _LIB[0]


_HANDLES: dict[bytes, int] = {}


def handle(model: Any) -> int | None:
    """The shim's copy of a Pinocchio model (an address), made once per distinct model; None
    when the shim is not available or its ABA differs from the Python binding's on this model."""
    lib = library()
    if lib is None:
        return None
    text = model.saveToString().encode()
    key = hashlib.sha1(text).digest()
    if key in _HANDLES:
        return _HANDLES[key]
    h = lib.lib.nb_model_new(text, len(text))
    if not h:
        return None
    if not _agrees(lib, h, model):
        lib.lib.nb_model_free(h)
        _HANDLES[key] = None  # type: ignore[assignment]
        return None
    _HANDLES[key] = h
    weakref.finalize(lib, lib.lib.nb_model_free, h)
    return h


def _agrees(lib: NativeLibrary, h: int, model: Any) -> bool:
    """The shim's ABA equals the Python binding's at a few random states (to 1e-12, relative)."""
    import pinocchio as pin

    data = model.createData()
    rng = np.random.default_rng(12345)
    for _ in range(3):
        q = pin.integrate(model, pin.neutral(model), rng.normal(size=model.nv))
        v, tau = rng.normal(size=model.nv), rng.normal(size=model.nv)
        want = pin.aba(model, data, q, v, tau)
        got = np.zeros(model.nv)
        lib.lib.nb_aba(h, q.ctypes.data, v.ctypes.data, tau.ctypes.data, got.ctypes.data)
        if not np.allclose(got, want, rtol=1e-12, atol=1e-12 * (1.0 + np.max(np.abs(want)))):
            return False
    return True


def status() -> str:
    """One line: whether runs use the compiled shim, and why not."""
    m = mode()
    if m == "0":
        return "Python path (NLINKBLN_NATIVE=0)"
    path = library_path()
    if path.is_file():
        return f"compiled Pinocchio shim ({path})"
    failed = path.parent / "failed.txt"
    if failed.is_file():
        first = next((ln for ln in failed.read_text().splitlines() if ln.strip()), "")
        return f"Python path (the shim's build failed: {first[:120]}; see {failed})"
    return "Python path (the compiled Pinocchio shim is not built)"
