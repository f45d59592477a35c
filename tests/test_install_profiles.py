"""Install profiles: the daemon runs with every optional package hidden (as on a
``pip install gyrod``), and each feature that needs an extra says which, in one line, exit 2.

Packages are hidden in a child process by a meta-path finder that refuses them, so the
test runs in the full test environment; ``docs/install.md`` has the sizes of real fresh
installs of each profile."""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gyrod.estimators import jit
from gyrod.extras import OPTIONAL

#: what ``pip install gyrod`` leaves out: the extras' packages and the test-only references
NOT_IN_DAEMON = ("rerun", "rerun_bindings", "rerun_cli", "scipy", "matplotlib", "allantools", "imufusion",
                 "filterpy", "pandas")

_RUNNER = r"""
import sys, importlib.abc
HIDDEN = set(sys.argv[1].split(","))
class Hide(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".", 1)[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from gyrod.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _run(hidden: tuple[str, ...], args: list[str], cwd: Path,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", _RUNNER, ",".join(hidden), *args], capture_output=True,
                          text=True, timeout=600, cwd=cwd, env=env or dict(os.environ))


def _log(path: Path, n: int = 4000, seed: int = 5) -> Path:
    rng = np.random.default_rng(seed)
    r = rng.normal(0.0, 0.3, (n, 3)) + np.array([0.5, -0.2, 0.1])
    with open(path, "w", encoding="utf-8") as f:
        f.write("t_us,gx_dps,gy_dps,gz_dps\n")
        for i in range(n):
            f.write(f"{i * 10_000},{r[i, 0]:.5f},{r[i, 1]:.5f},{r[i, 2]:.5f}\n")
    return path


def test_the_daemon_runs_with_every_optional_package_hidden(tmp_path: Path) -> None:
    log = _log(tmp_path / "still.csv")
    out = tmp_path / "out.csv"
    state = tmp_path / "state.json"
    res = _run(NOT_IN_DAEMON, ["--replay", str(log), "--speed", "max", "--warmup-s", "20", "--warmup-min-s", "15",
                               "--out", f"csv:{out}", "--state-file", str(state), "--summary-json",
                               "--status", "off"], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    p = summary["pipeline"]
    # every sample out: the 20 s warm-up's 2000 unmodelled, then 2000 filtered
    assert p["samples_out"] == 4000 and p["unmodelled_out"] == 2000
    assert not set(NOT_IN_DAEMON) & set(summary["heavy_modules"])
    assert out.stat().st_size > 0 and json.loads(state.read_text(encoding="utf-8"))


@pytest.mark.parametrize(("args", "extra"), [
    (["analyze", "{log}"], "analysis"),
    (["compare", "{log}"], "analysis"),
    (["--replay", "{log}", "--speed", "max", "--rerun", "save:{tmp}/a.rrd", "--status", "off"], "viewer"),
])
def test_a_feature_of_an_extra_names_it(tmp_path: Path, args: list[str], extra: str) -> None:
    log = _log(tmp_path / "still.csv")
    argv = [a.format(log=log, tmp=tmp_path) for a in args]
    res = _run(NOT_IN_DAEMON, argv, tmp_path)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert f"pip install 'gyrod[{extra}]'" in lines[0] and "Traceback" not in res.stderr


def test_numba_missing_without_built_kernels_says_what_to_do(tmp_path: Path) -> None:
    log = _log(tmp_path / "still.csv")
    empty = tmp_path / "kernels"
    empty.mkdir(mode=0o700)
    env = {**os.environ, jit.KERNEL_DIR_ENV: str(empty), jit.MODE_ENV: "auto"}
    res = _run((*NOT_IN_DAEMON, "numba", "llvmlite"), ["--replay", str(log), "--speed", "max", "--status", "off"],
               tmp_path, env)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "kernels --build" in lines[0] and str(empty) in lines[0]


def test_the_emulator_runs_without_numba_or_built_kernels(tmp_path: Path) -> None:
    """``gyrod emulate`` encodes, it never decodes: it must not need the compiled decoder."""
    log = _log(tmp_path / "still.csv", n=200)
    empty = tmp_path / "kernels"
    empty.mkdir(mode=0o700)
    env = {**os.environ, jit.KERNEL_DIR_ENV: str(empty), jit.MODE_ENV: "auto"}
    res = _run((*NOT_IN_DAEMON, "numba", "llvmlite"), ["emulate", str(log), "--pty", "--count", "50", "--speed", "100"],
               tmp_path, env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "50 samples sent; 1000 bytes written" in res.stderr + res.stdout


def test_libraries_are_found_after_numba_is_uninstalled(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A vehicle install removes numba after building: the key must not change with it."""
    source = Path(jit.__file__).parents[1] / "estimators" / "kalman.py"
    monkeypatch.setenv(jit.KERNEL_DIR_ENV, str(tmp_path))
    with_numba = jit.source_key(source)
    (tmp_path / jit.BUILT_WITH_FILE).write_text(importlib.metadata.version("numba"), encoding="ascii")
    real_version = importlib.metadata.version

    def no_numba(name: str) -> str:
        if name == "numba":
            raise importlib.metadata.PackageNotFoundError(name)
        return real_version(name)

    monkeypatch.setattr(importlib.metadata, "version", no_numba)
    assert jit.source_key(source) == with_numba
    (tmp_path / jit.BUILT_WITH_FILE).write_text("0.0.1", encoding="ascii")  # built by another numba
    assert jit.source_key(source) != with_numba


def test_every_optional_module_is_imported_lazily() -> None:
    """No module of the daemon's path imports an extra's package at its top: importing them
    all with the extras hidden works."""
    modules = ["gyrod.cli", "gyrod.commands.run", "gyrod.daemon", "gyrod.config", "gyrod.pipeline",
               "gyrod.drivers.serial_port", "gyrod.drivers.mavlink_in", "gyrod.outputs.mavout",
               "gyrod.outputs.files", "gyrod.rerun_spec", "gyrod.replay", "gyrod.replay.csvlog",
               "gyrod.replay.ulog", "gyrod.replay.tlog", "gyrod.replay.dataflash", "gyrod.state_file",
               "gyrod.commands.kernels", "gyrod.commands.emulate"]
    code = ("import importlib\n" + _RUNNER.split("from gyrod.cli")[0]
            + f"for m in {modules!r}:\n    importlib.import_module(m)\n"
            + "bad = sorted(m for m in sys.modules if m.split('.')[0] in HIDDEN)\nassert not bad, bad\n")
    res = subprocess.run([sys.executable, "-c", code, ",".join(NOT_IN_DAEMON)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert {"rerun", "scipy", "matplotlib"} <= set(OPTIONAL)
