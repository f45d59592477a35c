"""Build the kernel libraries of :mod:`gyrod.estimators.jit` ahead of time (``gyrod kernels --build``).

In a process where the kernel modules are imported under numba's JIT (``GYROD_KERNELS=jit``,
set by :func:`build` before it imports them), every method is prepared
(:func:`gyrod.estimators.methods.prepare`: identification, a block, a gap, a refit; the MAVLink,
serial and steady-state kernels by the ``prepare`` of :mod:`gyrod.hotpath.mavlink_host`,
:mod:`gyrod.drivers.adxrs300.decoder` and :mod:`gyrod.hotpath.active_host`), which
compiles each kernel the daemon calls from Python for the argument types it really passes;
numba's ``pycc`` then compiles those functions, with the kernels they call, into one C
extension per module, written beside a JSON file of the signatures the guard checks.  Needs
a C compiler (``cc``); takes ~10-20 s per module on this machine.

numba marks ``pycc`` as deprecated; it is in numba 0.68 (the pinned range).  When it goes, this
builder must move (e.g. to numba's successor tool); the run-time side only loads a C extension.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

from gyrod.estimators import jit


def _spec(t: Any) -> Any:
    """The guard's form of a numba type: [dtype, ndim] for a C array, a scalar's name, or
    ``{"tuple": [...]}`` for a tuple of those."""
    from numba.core import types  # noqa: PLC0415

    if isinstance(t, types.Array):
        if t.layout != "C" or not t.mutable:
            raise ValueError(f"kernel argument {t} is not a writeable C-contiguous array")
        return [str(t.dtype), t.ndim]
    if t in (types.float64, types.int64):
        return str(t)
    if isinstance(t, types.Tuple | types.UniTuple):
        return {"tuple": [_spec(e) for e in t.types]}
    raise ValueError(f"kernel argument type {t} is not supported by the ahead-of-time build")


def build(directory: Path | None = None, modules: tuple[str, ...] = jit.KERNEL_MODULES) -> list[Path]:
    """Compile ``modules``' kernels into ``directory`` (default :func:`jit.kernel_dir`); older
    libraries of the same modules are removed.  Returns the libraries written."""
    import json  # noqa: PLC0415

    os.environ[jit.MODE_ENV] = "jit"  # the kernels must be numba dispatchers in this process
    import numba  # noqa: PLC0415

    from gyrod.estimators.methods import method_names, prepare  # noqa: PLC0415

    for name in method_names():
        prepare(name)
    from gyrod.compiled_path.rows_host import prepare as prepare_rows  # noqa: PLC0415
    from gyrod.drivers.adxrs300.decoder import prepare as prepare_serial  # noqa: PLC0415
    from gyrod.estimators.ring_kernel import prepare as prepare_ring  # noqa: PLC0415
    from gyrod.hotpath.active_host import prepare as prepare_active  # noqa: PLC0415
    from gyrod.hotpath.mavlink_host import prepare as prepare_mavlink  # noqa: PLC0415

    prepare_mavlink()
    prepare_ring()
    prepare_serial()
    prepare_active()
    prepare_rows()
    out = jit.kernel_dir() if directory is None else directory
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    # lets an install without numba find these libraries (jit._numba_version)
    (out / jit.BUILT_WITH_FILE).write_text(importlib.metadata.version("numba"), encoding="ascii")
    written = []
    for modname in modules:
        mod = importlib.import_module(modname)
        source = mod.__file__
        assert source is not None
        exports: dict[str, Any] = {}
        signatures: dict[str, list[Any]] = {}
        only: tuple[str, ...] | None = getattr(mod, "AOT_EXPORTS", None)  # a module may name its exports
        for attr, obj in vars(mod).items():
            if not isinstance(obj, numba.core.registry.CPUDispatcher) or obj.py_func.__module__ != modname:
                continue
            if only is not None and attr not in only:
                continue
            # the signatures Python calls can have (C-contiguous writeable arrays, int64 / float64
            # scalars); a kernel compiled for other types was only called from other kernels
            # (slices, literals), which hold their own copy
            callable_from_python = []
            for cand in obj.signatures:
                try:
                    callable_from_python.append((cand, [_spec(t) for t in cand]))
                except ValueError:
                    continue
            if not callable_from_python:
                continue
            if len(callable_from_python) != 1:
                raise ValueError(f"{modname}.{attr} was compiled for {len(callable_from_python)} signatures Python "
                                 "calls; the ahead-of-time build exports one")
            chosen, spec = callable_from_python[0]
            exports[attr] = (obj, chosen)
            signatures[attr] = spec
        so, sig = jit.library_paths(modname, source, out)
        libname = jit.library_name(modname, jit.source_key(source))
        with tempfile.TemporaryDirectory(prefix="gyrod-kernels-") as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pycc's deprecation notice (module docstring)
            from numba.pycc import CC  # noqa: PLC0415

            cc = CC(libname)
            cc.output_dir = tmp
            cc.verbose = False
            for attr, (disp, chosen) in exports.items():
                cc.export(attr, disp.nopython_signatures[disp.signatures.index(chosen)])(disp.py_func)
            cc.compile()
            (built,) = Path(tmp).glob(libname + "*")
            for old in out.glob(f"gyrod_kernels_{modname.rsplit('.', 1)[-1]}_*"):
                old.unlink()
            sig.write_text(json.dumps(signatures), encoding="utf-8")
            shutil.move(str(built), so)
        os.chmod(so, 0o700)
        os.chmod(sig, 0o600)
        written.append(so)
    return written


def status(directory: Path | None = None, check_use: bool = False) -> list[dict[str, Any]]:
    """Per kernel module: its source key, whether a matching library is in the directory and,
    with ``check_use`` (imports the module), whether its kernels run from that library (a
    module whose kernels are declared with ``numba.njit`` rather than ``jit.njit`` does not)."""
    import importlib.util  # noqa: PLC0415

    rows = []
    for modname in jit.KERNEL_MODULES:
        spec = importlib.util.find_spec(modname)
        source = spec.origin if spec is not None else None
        if source is None:
            continue
        so, _ = jit.library_paths(modname, source, directory)
        row: dict[str, Any] = {"module": modname, "key": jit.source_key(source), "library": str(so),
                               "built": so.is_file()}
        if check_use:
            mod = importlib.import_module(modname)
            row["in_use"] = jit.using_library(mod)
            # a module that exports nothing (its kernels are compiled into their callers')
            row["callees_only"] = getattr(mod, "AOT_EXPORTS", None) == ()
        rows.append(row)
    return rows
