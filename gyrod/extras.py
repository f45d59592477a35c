"""Optional packages and the install extra that brings each (``pyproject.toml``).

The daemon's own install (``pip install gyrod``) holds what it needs on a vehicle: numpy,
PyWavelets, pyserial, pymavlink, pyulog and the kernels (numba's JIT, or libraries built
ahead of time, ``gyrod kernels --build``).  The viewer, the analysis and lab commands come
in extras, and every import of one of their packages is lazy: a run that needs a package
that is not installed stops with one line naming the extra (exit 2), never a traceback.
docs/install.md lists the profiles and their measured sizes.
"""

from __future__ import annotations

from gyrod.errors import ConfigError

#: top-level module -> (distribution name, the extra that installs it)
OPTIONAL: dict[str, tuple[str, str]] = {
    "rerun": ("rerun-sdk", "viewer"),
    "scipy": ("scipy", "analysis"),
    "matplotlib": ("matplotlib", "analysis"),
    # in the daemon's install; "" marks a vehicle install that removed it (docs/install.md)
    "numba": ("numba", ""),
    "llvmlite": ("numba", ""),
    "imufusion": ("imufusion", "lab"),
}


def missing_extra(module_name: str | None) -> tuple[str, str] | None:
    """(distribution, extra) for a module that belongs to an extra, None for any other."""
    if not module_name:
        return None
    return OPTIONAL.get(module_name.split(".", 1)[0])


def needs_message(module_name: str, what: str = "this") -> str:
    """The one-line message for ``module_name`` missing (it must be in :data:`OPTIONAL`)."""
    dist, extra = OPTIONAL[module_name.split(".", 1)[0]]
    if extra == "":
        from gyrod.estimators.jit import kernel_dir  # noqa: PLC0415

        return (f"{what} needs its kernels: none built ahead of time for this source in {kernel_dir()} "
                "and numba is not installed: reinstall it (pip install 'numba>=0.68,<0.69'), or build them "
                "(gyrod kernels --build) where numba is installed with the same Python, numpy and CPU, and "
                "copy that directory here (docs/install.md)")
    return f"{what} needs {dist}, which is not installed: pip install 'gyrod[{extra}]' (or 'gyrod[all]')"


class MissingExtra(ConfigError):
    """An optional package a requested feature needs is not installed (exit 2)."""

    def __init__(self, module_name: str, what: str = "this") -> None:
        super().__init__(needs_message(module_name, what))
