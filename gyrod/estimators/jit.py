"""Compiled kernels: numba's JIT, or the same kernels compiled ahead of time (no numba at run time).

Loading even a cached numba kernel costs a process ~130 MB of resident memory (LLVM, numba's
typing and lowering registries, and the scipy.linalg numba binds to) and ~0.4 s; on a 512 MB
board beside an autopilot that is most of gyrod's footprint.  So a kernel module decorates its
kernels with :func:`njit` instead of ``numba.njit``:

* when the kernel directory holds a library built ahead of time from **this exact source
  file** (``gyrod kernels --build``: numba's ``pycc`` compiles the same Python functions to a C
  extension), ``njit`` returns that library's compiled function behind an argument guard, and
  numba is never imported.  A kernel with no export of its own (one only called from other
  kernels, inlined there) is left as the plain Python function;
* otherwise (no library, an outdated one, ``GYROD_KERNELS=jit``) it is exactly
  ``numba.njit(**options)(fn)``, with numba's own cache.

A library is keyed by a hash of the module's source bytes, the numba and numpy versions, the
Python build and the machine; an edited source simply no longer finds its library (the JIT
is used until the next build).  The guard checks every argument against the signature the
library was built for (dtype, dimensions, C-contiguous, writeable arrays; float and int
scalars) and raises TypeError for anything else: a compiled ``pycc`` function does no such
check and would read the wrong memory.  Libraries are only loaded from a directory and files
owned by this user and not writable by group or others.

The kernel directory is ``$GYROD_KERNEL_DIR``, else ``$XDG_CACHE_HOME/gyrod/kernels`` or
``~/.cache/gyrod/kernels``; the systemd unit puts it in the state directory
(docs/operations.md).  Results are bit-identical to the JIT's (``tests/test_kernels.py``).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import inspect
import json
import logging
import os
import platform
import stat
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

log = logging.getLogger("gyrod.kernels")

KERNEL_DIR_ENV = "GYROD_KERNEL_DIR"
MODE_ENV = "GYROD_KERNELS"  #: "jit" ignores the libraries built ahead of time
#: bump when the library format or the guard's contract changes
BUILD_FORMAT = 1
#: the modules whose kernels ``gyrod kernels --build`` compiles
KERNEL_MODULES = ("gyrod.estimators.kalman", "gyrod.estimators.ratekf", "gyrod.hotpath.crypto",
                  "gyrod.hotpath.mavlink_kernel", "gyrod.drivers.adxrs300.serial_kernel",
                  "gyrod.estimators.ring_kernel", "gyrod.hotpath.active_kernel", "gyrod.compiled_path.rows_kernel")
_DTYPES = {"float64": np.dtype(np.float64), "int64": np.dtype(np.int64), "bool": np.dtype(np.bool_),
           "uint8": np.dtype(np.uint8), "uint16": np.dtype(np.uint16), "uint32": np.dtype(np.uint32),
           "int16": np.dtype(np.int16)}


def kernel_dir() -> Path:
    """Where libraries built ahead of time live (see the module docstring)."""
    env = os.environ.get(KERNEL_DIR_ENV)
    if env:
        return Path(env)
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache) / "gyrod" / "kernels"


def _module_path(module_name: str) -> Path:
    """The source file of a module of this package, found without importing it."""
    package_root = Path(__file__).resolve().parents[2]  # the folder holding gyrod/
    parts = module_name.split(".")
    path = package_root.joinpath(*parts).with_suffix(".py")
    if not path.is_file() and parts[:2] == ["gyrod", "drivers"]:
        # a source tree: gyrod.drivers is the folder drivers/ (pyproject.toml's package-dir)
        path = package_root.joinpath(*parts[1:]).with_suffix(".py")
    return path


def source_key(source_path: str | Path) -> str:
    """The library key of a kernel module's source file (16 hex digits).

    A library holds compiled copies of the kernels it calls from other kernel modules (the
    pipeline's steady state calls ms-rate's filter kernel, the MAVLink encoder the SHA-256),
    so the key covers the sources of every module in :data:`KERNEL_MODULES` too: editing any
    kernel retires every library built before the edit, never a stale copy inside another."""
    h = hashlib.sha256()
    h.update(f"{BUILD_FORMAT}|{_numba_version()}|{np.__version__}|{sys.version}|{platform.machine()}|".encode())
    h.update(Path(source_path).read_bytes())
    h.update(_kernel_sources_digest())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def _kernel_sources_digest() -> bytes:
    """SHA-256 of the sources of :data:`KERNEL_MODULES` (read once per process: installed
    sources do not change under a running process)."""
    h = hashlib.sha256()
    for name in KERNEL_MODULES:
        path = _module_path(name)
        h.update(path.read_bytes() if path.is_file() else name.encode())
    return h.digest()


#: file in the kernel directory naming the numba version its libraries were built with
BUILT_WITH_FILE = "numba-version"


def _numba_version() -> str:
    """The installed numba's version; without numba (a vehicle install that ships libraries
    built elsewhere, docs/install.md) the version the kernel directory's libraries were built
    with (:data:`BUILT_WITH_FILE`), so that they still match; "none" when neither is there."""
    try:
        return importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        try:
            return (kernel_dir() / BUILT_WITH_FILE).read_text(encoding="ascii").strip() or "none"
        except (OSError, UnicodeDecodeError):
            return "none"


def library_name(module_name: str, key: str) -> str:
    """The extension module name of ``module_name``'s library with ``key``."""
    return f"gyrod_kernels_{module_name.rsplit('.', 1)[-1]}_{key}"


def library_paths(module_name: str, source_path: str | Path, directory: Path | None = None) -> tuple[Path, Path]:
    """(extension file, signature file) of the library that matches this source."""
    d = kernel_dir() if directory is None else directory
    name = library_name(module_name, source_key(source_path))
    return d / (name + importlib.machinery.EXTENSION_SUFFIXES[0]), d / (name + ".json")


def _trusted(path: Path) -> bool:
    """Owned by this user and not writable by group or others (a library is executable code)."""
    st = path.stat()
    return st.st_uid == os.geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def load_library(module_name: str, source_path: str | Path) -> tuple[ModuleType, dict[str, Any]] | None:
    """The loaded library of ``module_name`` built from this source and its signatures, or
    None (none built, outdated, untrusted, or ``GYROD_KERNELS=jit``)."""
    if os.environ.get(MODE_ENV, "auto") == "jit":
        return None
    so, sig = library_paths(module_name, source_path)
    if not (so.is_file() and sig.is_file()):
        return None
    if not (_trusted(so.parent) and _trusted(so) and _trusted(sig)):
        log.warning("ignoring the compiled kernels in %s: not owned by this user or writable by others", so.parent)
        return None
    signatures: dict[str, Any] = json.loads(sig.read_text(encoding="utf-8"))
    name = library_name(module_name, source_key(source_path))
    mod = sys.modules.get(name)
    if mod is None:
        spec = importlib.util.spec_from_file_location(name, so)
        if spec is None or spec.loader is None:
            return None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        sys.modules[name] = mod
    return mod, signatures


class CompiledKernel:
    """A kernel from a library built ahead of time, behind a check of every argument against
    ``signature`` (a list of ``[dtype, ndim]`` for C-contiguous writeable arrays,
    ``"float64"`` / ``"int64"`` for scalars, ``{"tuple": [...]}`` for a tuple of those):
    TypeError naming the argument for anything else, never a wrong read."""

    __slots__ = ("__name__", "_arrays", "_compiled", "_floats", "_ints", "_n", "_tuples")

    def __init__(self, name: str, compiled: Callable[..., Any], signature: list[Any]) -> None:
        self.__name__ = name
        self._compiled = compiled
        self._arrays = [(i, _DTYPES[s[0]], int(s[1])) for i, s in enumerate(signature) if isinstance(s, list)]
        self._floats = [i for i, s in enumerate(signature) if s == "float64"]
        self._ints = [i for i, s in enumerate(signature) if s == "int64"]
        #: the tuple arguments, each checked as the arguments of a call are
        self._tuples = [(i, CompiledKernel(f"{name} argument {i}", compiled, s["tuple"]))
                        for i, s in enumerate(signature) if isinstance(s, dict)]
        self._n = len(signature)

    def __call__(self, *args: Any) -> Any:
        return self._compiled(*self.checked(args))

    def checked(self, args: tuple[Any, ...]) -> tuple[Any, ...]:
        """``args`` checked against the signature (TypeError as the call raises), with the
        scalars converted: what the compiled function may be called with."""
        name = self.__name__
        if len(args) != self._n:
            raise TypeError(f"{name}: {self._n} arguments expected, got {len(args)}")
        ndarray = np.ndarray
        for i, dt, nd in self._arrays:
            a = args[i]
            # flags.carray: C-contiguous, aligned and writeable; dtype by identity first (fast path)
            if not (type(a) is ndarray and (a.dtype is dt or a.dtype == dt) and a.ndim == nd and a.flags.carray):
                raise TypeError(f"{name}: argument {i} must be a C-contiguous writeable {nd}-d {dt} array, "
                                f"got {type(a).__name__} {getattr(a, 'dtype', '')}; rebuild the kernels "
                                f"(gyrod kernels --build) or set {MODE_ENV}=jit")
        if not (self._floats or self._ints or self._tuples):
            return args
        conv = list(args)
        for i, sub in self._tuples:
            if type(conv[i]) is not tuple:
                raise TypeError(f"{name}: argument {i} must be a tuple, got {type(conv[i]).__name__}")
            conv[i] = sub.checked(conv[i])
        for i in self._floats:
            conv[i] = float(conv[i])
        for i in self._ints:
            if isinstance(conv[i], float | np.floating | bool):
                raise TypeError(f"{name}: argument {i} must be an integer, got {type(conv[i]).__name__}")
            conv[i] = int(conv[i])
        return tuple(conv)

    @property
    def compiled(self) -> Callable[..., Any]:
        """The compiled function without the check: only for arguments :meth:`checked` passed
        (the same array objects, Python ints and floats in the scalar places)."""
        return self._compiled


def is_compiled_library_kernel(kernel: Any) -> bool:
    """True when ``kernel`` runs from a library built ahead of time (a :class:`CompiledKernel`)."""
    return isinstance(kernel, CompiledKernel)


def guarded(name: str, compiled: Callable[..., Any], signature: list[Any]) -> CompiledKernel:
    """``compiled`` behind the argument check of :class:`CompiledKernel`."""
    return CompiledKernel(name, compiled, signature)


def _stamp_cache(disp: Any, fn: Callable[..., Any], source: str) -> None:
    """Make numba's on-disk cache of ``disp`` follow every kernel source, not only its own file.

    numba keys a cached kernel by its own file's time stamp and size: a kernel that calls one
    from another file (the pipeline's steady state calls ms-rate's filter, the MAVLink encoder
    the SHA-256) keeps a stale copy of the callee when only the callee's file changes.  So the
    cache of every kernel carries :func:`source_key` (all kernel sources, numba, numpy, Python)
    in a stamp file beside numba's index; a kernel whose stamp differs, or has none, has its
    cache flushed here, before its first call: it is compiled again, then cached again."""
    cache = getattr(disp, "_cache", None)
    path = getattr(cache, "cache_path", None)
    if cache is None or path is None:
        return
    key = source_key(source)
    stamp = Path(path) / f"{fn.__module__}.{fn.__qualname__}.gyrod-key"
    try:
        if stamp.read_text(encoding="ascii") == key:
            return
    except (OSError, UnicodeDecodeError):
        pass
    cache.flush()
    try:
        stamp.write_text(key, encoding="ascii")
    except OSError as e:  # a read-only install: numba caches nothing there either
        log.debug("cannot stamp the kernel cache of %s: %s", fn.__qualname__, e)


def njit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """Decorator for a kernel: the function compiled ahead of time when a matching library is
    built, else ``numba.njit(**options)(fn)`` (see the module docstring)."""

    def decorate(fn: Callable[..., Any]) -> Any:
        source = inspect.getsourcefile(fn)
        lib = load_library(fn.__module__, source) if source else None
        if lib is not None:
            mod, signatures = lib
            if fn.__name__ in signatures:
                return guarded(fn.__name__, getattr(mod, fn.__name__), signatures[fn.__name__])
            return fn  # only called from the compiled kernels, which hold their own copy
        import numba  # noqa: PLC0415 (only when no library was built)

        disp = numba.njit(**options)(fn)
        if options.get("cache") and source:
            _stamp_cache(disp, fn, source)
        return disp

    return decorate


def using_library(module: ModuleType) -> bool:
    """True when ``module``'s kernels run from a library built ahead of time (it declares them
    with :func:`njit` and a matching library was loaded when it was imported)."""
    return any(isinstance(v, CompiledKernel) for v in vars(module).values())
