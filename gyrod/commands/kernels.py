"""``gyrod kernels [--build] [--dir DIR] [--json]``: the compiled kernels built ahead of time.

Without ``--build``: for each kernel module, whether a library built from its current source is
in the kernel directory (then a daemon loads no numba: ~130 MB and ~0.4 s less per start).
``--build`` compiles them (numba's pycc and a C compiler; run once after installing or
upgrading gyrod, as the user the daemon runs as).  See :mod:`gyrod.estimators.jit`.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from gyrod.console import err, out
from gyrod.errors import ConfigError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod kernels",
        description="Compile gyrod's numba kernels ahead of time, so the daemon runs without numba "
                    "(less memory, faster start). The directory is $GYROD_KERNEL_DIR, else ~/.cache/gyrod/kernels.",
    )
    p.add_argument("--build", action="store_true", help="build the libraries for the current source (needs cc)")
    p.add_argument("--dir", metavar="DIR", help="kernel directory (sets GYROD_KERNEL_DIR for this command)")
    p.add_argument("--json", action="store_true", help="print the status as JSON")
    return p


def run(args: argparse.Namespace) -> int:
    from gyrod.estimators import jit  # noqa: PLC0415

    if args.dir:
        os.environ[jit.KERNEL_DIR_ENV] = str(Path(args.dir).resolve())
    if args.build:
        from gyrod.kernel_build import build  # noqa: PLC0415

        if not any(os.access(os.path.join(d, "cc"), os.X_OK) for d in os.environ.get("PATH", "").split(os.pathsep)):
            raise ConfigError("gyrod kernels --build needs a C compiler (cc) on PATH; the daemon uses numba's JIT "
                              "without one")
        if not args.json:
            err(f"gyrod kernels: compiling into {jit.kernel_dir()} (about a minute) ...")
        for path in build():
            if not args.json:
                err(f"gyrod kernels: wrote {path}")
    from gyrod.kernel_build import status  # noqa: PLC0415

    rows = status(check_use=not args.build)  # after a build this process holds the JIT kernels
    if args.json:
        out(json.dumps({"kernel_dir": str(jit.kernel_dir()), "modules": rows}))
    else:
        out(f"kernel directory {jit.kernel_dir()}")
        width = max((len(r["module"]) for r in rows), default=0)
        for r in rows:
            state = "built" if r["built"] else "not built"
            if "in_use" in r:
                if r.get("callees_only"):
                    state += ", compiled into its callers' libraries"
                else:
                    state += ", in use" if r["in_use"] else ", not in use (numba JIT)"
            out(f"{r['module']:{width}s} {state}  {r['library']}")
    return 0
