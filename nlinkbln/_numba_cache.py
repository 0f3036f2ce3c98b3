"""Where numba caches the compiled kernels, when a cached kernel is stale, and the one-time
"compiling" notice.

Imported by the package ``__init__`` before numba, because numba reads ``NUMBA_CACHE_DIR``
when it is first imported.
"""

from __future__ import annotations

import functools
import hashlib
import os
import sys
import time
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import Any

PACKAGE_DIR = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def code_hash() -> str:
    """SHA-256 (16 hex digits) of every .py file of the package (path and content)."""
    h = hashlib.sha256()
    for f in sorted(PACKAGE_DIR.rglob("*.py")):
        h.update(str(f.relative_to(PACKAGE_DIR)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def install_cache_locator() -> None:
    """Make every cached kernel of this package stale when any of its modules changes.

    numba stamps a cached function with the hash of its own source file only, but a stage
    kernel inlines functions of other modules (the barrier of ``barriers/``, the deadzone, the
    network): editing those would leave the stage's cached machine code in use, silently. The
    locator installed here (first in numba's list, for files of this package only) keeps
    numba's choice of folder and stamps with :func:`code_hash` instead.
    """
    from numba.core import caching

    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    locators = getattr(impl, "_locator_classes", None)
    if not isinstance(locators, list):  # pragma: no cover - numba internals changed
        raise ImportError("nlinkbln needs numba's cache locators (numba >= 0.59); upgrade numba")
    if any(getattr(c, "_nlinkbln", False) for c in locators):
        return

    class PackageLocator(caching._CacheLocator):
        _nlinkbln = True

        def __init__(self, py_func: Any, py_file: str, path: str) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = path
            _OUR_CACHE_PATHS.add(path)

        def get_cache_path(self) -> str:
            return self._cache_path

        def get_source_stamp(self) -> str:
            return code_hash()

        def get_disambiguator(self) -> str:
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            try:
                Path(py_file).resolve().relative_to(PACKAGE_DIR)
            except ValueError:
                return None  # not ours: numba's own locators decide
            for base in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator):
                loc = base.from_function(py_func, py_file)
                if loc is not None:
                    return cls(py_func, py_file, loc.get_cache_path())
            return None

    locators.insert(0, PackageLocator)
    _tolerate_damaged_files(caching)


#: The folders numba caches this package's kernels in (filled as the locator is asked).
_OUR_CACHE_PATHS: set[str] = set()
_damage_said: list[str] = []


def _damaged(path: str, exc: BaseException) -> None:
    """Say once per process that a damaged cache file is being replaced."""
    if not _damage_said:
        _damage_said.append(path)
        print(
            f"nlinkbln: a cached kernel file is damaged ({os.path.basename(path)}: {type(exc).__name__}); "
            "recompiling the kernel",
            file=sys.stderr,
        )


def _tolerate_damaged_files(caching: Any) -> None:
    """A damaged index (.nbi) or data file (.nbc) of this package's cache is a cache miss: numba
    then compiles the kernel and writes both files anew (it would raise on the unpickling, and
    every run would fail). Only files in this package's cache folders (numba's other users keep
    numba's behaviour)."""
    files, cache = caching.IndexDataCacheFile, caching.Cache
    if getattr(files, "_nlinkbln_tolerant", False):
        return
    load_index, load_overload = files._load_index, cache.load_overload

    def _load_index(self: Any) -> Any:
        try:
            return load_index(self)
        except Exception as exc:
            if self._cache_path not in _OUR_CACHE_PATHS:
                raise
            _damaged(self._index_path, exc)
            return {}

    def _load_overload(self: Any, sig: Any, target_context: Any) -> Any:
        try:
            return load_overload(self, sig, target_context)
        except Exception as exc:
            if not getattr(self._impl.locator, "_nlinkbln", False):
                raise
            _damaged(self._cache_path, exc)
            return None

    files._load_index, cache.load_overload = _load_index, _load_overload
    files._nlinkbln_tolerant = True


#: SciPy's BLAS/LAPACK function tables, the only part of SciPy numba's compiled code calls.
BLAS_MODULES = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def preload_blas() -> list[str]:
    """Load SciPy's ``cython_blas`` and ``cython_lapack`` without running ``scipy.linalg``'s package.

    numba imports ``scipy.linalg.cython_blas`` when it loads its first kernel (the BLAS check of
    ``numba.np.arraymath``), and later looks the BLAS/LAPACK functions up in those two modules.
    Importing them runs ``scipy.linalg/__init__``, whose array-API layer clones numpy and so imports
    ``numpy.f2py``, ``numpy.ma`` and ``numpy.testing``: about a quarter of a second of every short
    command. The two extension modules themselves need none of it (they import only numpy), so they
    are loaded here from their files and registered under their names; numba's import then finds
    them. ``scipy.linalg`` is imported as usual by whoever asks for it later, and takes these
    same modules. Nothing is done when either is imported already or cannot be found (numba then
    imports them its usual way). Returns the names loaded here.
    """
    import importlib.machinery
    import importlib.util

    if any(name in sys.modules for name in (*BLAS_MODULES, "scipy.linalg")):
        return []
    try:
        spec = importlib.util.find_spec("scipy")  # finds, does not import, the package
    except (ImportError, ValueError):
        return []
    if spec is None or not spec.submodule_search_locations:
        return []
    folder = Path(next(iter(spec.submodule_search_locations))) / "linalg"
    files = {}
    for name in BLAS_MODULES:
        stem = name.rsplit(".", 1)[1]
        found = [folder / (stem + s) for s in importlib.machinery.EXTENSION_SUFFIXES if (folder / (stem + s)).is_file()]
        if not found:
            return []
        files[name] = found[0]
    loaded = []
    for name, path in files.items():
        mspec = importlib.util.spec_from_file_location(name, path)
        if mspec is None or mspec.loader is None:  # pragma: no cover - an extension file has a loader
            break
        module = importlib.util.module_from_spec(mspec)
        sys.modules[name] = module
        try:
            mspec.loader.exec_module(module)
        except Exception:  # a SciPy laid out otherwise: numba's own import decides
            del sys.modules[name]
            break
        loaded.append(name)
    return loaded


def user_cache_dir(env: MutableMapping[str, str] = os.environ) -> Path:
    """``$XDG_CACHE_HOME/nlinkbln`` (default ``~/.cache/nlinkbln``)."""
    base = env.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "nlinkbln"


def choose_cache_dir(
    env: MutableMapping[str, str] = os.environ,
    package_dir: Path = PACKAGE_DIR,
    writable: Callable[[Path], bool] = lambda p: os.access(p, os.W_OK),
) -> str | None:
    """Set ``NUMBA_CACHE_DIR`` to the user cache folder when it is unset and the package is read-only.

    numba caches beside the source (``__pycache__``) by default; an installation the user
    cannot write (a system site-packages) would then compile on every run. Returns the folder
    set, or None when nothing was changed.
    """
    if env.get("NUMBA_CACHE_DIR"):
        return None
    pycache = package_dir / "__pycache__"
    if writable(pycache if pycache.exists() else package_dir):
        return None
    folder = str(user_cache_dir(env) / "numba")
    env["NUMBA_CACHE_DIR"] = folder
    return folder


def cache_root() -> Path:
    """The folder numba writes its cache into for this package."""
    d = os.environ.get("NUMBA_CACHE_DIR")
    return Path(d) if d else PACKAGE_DIR / "__pycache__"


_announced = False


def announce_compilation() -> Callable[[], None]:
    """Say once on a TTY that the kernels are being compiled, when this source has no cache yet.

    Returns the function to call when compilation is done (it writes the marker that keeps
    later runs quiet).
    """
    global _announced
    from ._source import source_hash  # not .result: the kernels sit below the results

    marker = cache_root() / f"nlinkbln-{source_hash()}.compiled"
    if _announced or marker.exists():
        return lambda: None
    _announced = True
    if sys.stderr.isatty():
        print(
            f"nlinkbln: compiling the kernels (once for this version, about 10 s; cached in {cache_root()})",
            file=sys.stderr,
        )

    def done() -> None:
        try:
            marker.parent.mkdir(parents=True, exist_ok=True)
            os.close(os.open(marker, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644))  # a planted link: not followed
        except OSError:
            pass

    return done


class _HoldSigint:
    """Hold Ctrl-C while numba compiles or loads a kernel (numba's compiler lock is held), then
    deliver it (``numba:compiler_lock`` events, numba's public event API).

    A KeyboardInterrupt inside numba's compiler is lost (raised in a callback LLVM calls through
    ctypes, which swallows it: a 200 s run went on to completion) or leaves the kernel half-built
    (a later call fails with "no compiled object yet"). Held here, it is delivered when the lock is
    released, the kernel whole. Only in the main thread, where Python takes signals.
    """

    def __init__(self) -> None:
        self.depth = 0
        self.seen = False
        self.old: Any = None
        self.installed = False  # the listener is registered with numba
        self.seconds = 0.0  # wall time spent inside numba's compiler lock (compiling, loading caches)
        self._t0 = 0.0

    def _record(self, signum: int, frame: Any) -> None:
        self.seen = True

    def notify(self, event: Any) -> None:
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return
        if event.is_start:
            if self.depth == 0:
                self._t0 = time.perf_counter()
                try:
                    self.old = signal.signal(signal.SIGINT, self._record)
                except ValueError:  # pragma: no cover - not the main interpreter
                    self.old = None
            self.depth += 1
            return
        self.depth = max(self.depth - 1, 0)
        if self.depth == 0 and self._t0:
            self.seconds += time.perf_counter() - self._t0
            self._t0 = 0.0
        if self.depth or self.old is None:
            return
        old, self.old = self.old, None
        signal.signal(signal.SIGINT, old)
        if self.seen:
            self.seen = False
            from ._io import deliver_sigint

            deliver_sigint(old)  # Python's handler: KeyboardInterrupt, now the kernel is whole


_HOLD = _HoldSigint()


def compile_seconds() -> float:
    """Wall time [s] this process has spent in numba's compiler (compiling kernels or loading them
    from the cache), on the main thread; the difference across a call is that call's compilation."""
    return _HOLD.seconds


def hold_sigint_while_compiling() -> None:
    """Install :class:`_HoldSigint` (once per process)."""
    from numba.core import event

    class Hold(event.Listener):
        def on_start(self, e: Any) -> None:
            _HOLD.notify(e)

        def on_end(self, e: Any) -> None:
            _HOLD.notify(e)

    if not _HOLD.installed:
        event.register("numba:compiler_lock", Hold())
        _HOLD.installed = True
