"""The package layout: what the daemon's import pulls in, what the lab may be imported by, and
that a built wheel holds (and imports) every module of the source tree.

* The daemon's runtime import closure must not reach the lab, the Allan analysis, the rerun
  sink or the heavy optional dependencies (each is loaded only by the command or option that
  needs it).  Checked in a fresh interpreter, since this test process has imported everything;
  and a MAVLink daemon that warms up and filters over loopback UDP reports in its summary
  (``heavy_modules``) that it loaded no scipy (beyond what numba itself loads), pandas,
  matplotlib, pyarrow, pywt or rerun.
* Nothing outside ``gyrod/lab`` and ``gyrod/commands`` imports ``gyrod.lab``, not even lazily.
* setuptools drops a sub-package that ``pyproject.toml`` does not list from the wheel while an
  editable install still finds it, so the wheel is built, installed into a throwaway venv with
  ``--no-deps`` (its dependencies come from this venv's site-packages through a path file,
  without this venv's editable gyrod) and every module is imported from there.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: source folder -> the package it installs as (``[tool.setuptools] package-dir``)
SOURCE_ROOTS = {"gyrod": REPO / "gyrod", "gyrod.drivers": REPO / "drivers", "gyrod.replay": REPO / "replay"}
#: gyrod modules the daemon must not import at start-up (prefixes)
NOT_IN_DAEMON = ("gyrod.lab", "gyrod.analysis", "gyrod.outputs.rerun", "gyrod.outputs.mavout", "gyrod.mavlink",
                 "gyrod.commands", "gyrod.estimators.baselines", "gyrod.estimators.ratekf", "gyrod.drivers",
                 "gyrod.replay", "gyrod.estimators.paper", "gyrod.estimators.kalman", "gyrod.outputs.files")
#: third-party modules the daemon must not import at start-up
HEAVY = ("rerun", "allantools", "matplotlib", "pymavlink", "serial", "scipy", "pyulog", "pandas", "pyarrow", "pywt",
         "numba", "llvmlite")
#: what numba loads itself once it compiles or loads a kernel (its linear algebra binds to scipy's LAPACK)
NUMBA_OWN = {"numba", "llvmlite", "scipy", "scipy.linalg"}


def source_modules() -> list[str]:
    """Every module of the source tree, by its installed dotted name (``__main__`` left out:
    importing it runs the CLI)."""
    names: list[str] = []
    for pkg, root in SOURCE_ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            rel = path.relative_to(root).with_suffix("").parts
            if rel[-1] == "__init__":
                rel = rel[:-1]
            name = ".".join((pkg, *rel))
            if name != "gyrod.__main__":
                names.append(name)
    return names


def test_daemon_import_closure_leaves_out_the_lab_and_heavy_dependencies() -> None:
    code = "import json, sys\nimport gyrod.daemon\nprint(json.dumps(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    loaded = set(json.loads(res.stdout.strip().splitlines()[-1]))
    assert "gyrod.daemon" in loaded
    bad = sorted(m for m in loaded if m.startswith(NOT_IN_DAEMON))
    assert bad == [], f"gyrod.daemon imports {bad} at start-up"
    heavy = sorted(m for m in HEAVY if m in loaded)
    assert heavy == [], f"gyrod.daemon imports {heavy} at start-up"


def test_a_mavlink_daemon_loads_only_what_it_uses(tmp_path: Path) -> None:
    """A real ``gyrod --mavlink`` in a fresh interpreter: RAW_IMU in over loopback UDP (the
    emulator), a 2 s warm-up, filtered HIGHRES_IMU out; its summary lists the heavy modules
    it loaded.  ms-rate needs numba (and what numba loads itself); nothing else heavy."""
    from e2e_util import Receiver, finish, free_udp_port, gyrod

    from gyrod.lab.simulate import simulate_adxrs300
    from gyrod.replay.csvlog import write_csv_log

    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(6.0, 100.0, seed=3))
    p_in, p_out = free_udp_port(), free_udp_port()
    rx = Receiver(p_out)
    rx.start()
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}", "--warmup-s", "2",
                   "--summary-json", "--status", "off", cwd=tmp_path)
    try:
        assert rx.wait_for(lambda g: len(g.heartbeats) >= 1, 60), "daemon sent no heartbeat"
        emu = gyrod("emulate", str(log), "--mavlink", f"udpout:127.0.0.1:{p_in}", "--speed", "3")
        assert emu.wait(timeout=60) == 0, finish(emu)[1]
        assert rx.wait_for(lambda g: len(g.highres) >= 100, 20), "no filtered sample came out"
    finally:
        out, err = finish(daemon)
        rx.stop()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["pipeline"]["samples_out"] > 0, err
    loaded = set(summary["heavy_modules"])
    assert loaded - NUMBA_OWN == set(), f"the MAVLink daemon loaded {sorted(loaded - NUMBA_OWN)}"
    assert not {"scipy.signal", "scipy.special", "scipy.optimize"} & loaded


def _imports(path: Path) -> set[str]:
    """Every module named by an import statement anywhere in ``path`` (lazy ones included)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names)
    return found


def test_only_the_lab_and_the_commands_import_the_lab() -> None:
    desk = (REPO / "gyrod" / "lab", REPO / "gyrod" / "commands")
    offenders = []
    for root in SOURCE_ROOTS.values():
        for path in root.rglob("*.py"):
            if any(path.is_relative_to(d) for d in desk):
                continue
            hits = sorted(m for m in _imports(path) if m == "gyrod.lab" or m.startswith("gyrod.lab."))
            if hits:
                offenders.append(f"{path.relative_to(REPO)}: {hits}")
    assert offenders == []


def test_every_package_is_listed_in_pyproject() -> None:
    import tomllib

    listed = set(tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]["packages"])
    packages = {m for m in source_modules() if m in SOURCE_ROOTS or _is_package(m)}
    assert sorted(packages - listed) == [], "sub-packages missing from [tool.setuptools] packages"


def _is_package(name: str) -> bool:
    for pkg, root in SOURCE_ROOTS.items():
        if name == pkg or name.startswith(pkg + "."):
            rest = name[len(pkg) + 1:].split(".") if name != pkg else []
            if (root.joinpath(*rest) / "__init__.py").is_file():
                return True
    return False


WHEEL_CHECK = r"""
import importlib, json, pkgutil, sys, sysconfig
from pathlib import Path
site = Path(sysconfig.get_paths()["purelib"]).resolve()
import gyrod
found = sorted(m.name for m in pkgutil.walk_packages(gyrod.__path__, "gyrod.") if m.name != "gyrod.__main__")
outside = []
for name in ["gyrod", *found]:
    mod = importlib.import_module(name)
    if not Path(mod.__file__).resolve().is_relative_to(site):
        outside.append(f"{name}: {mod.__file__}")
print(json.dumps({"modules": ["gyrod", *found], "outside": outside}))
"""


def test_wheel_holds_and_imports_every_module(tmp_path: Path) -> None:
    # built from a clean copy: pip builds in the source tree, and a build/ left there by an
    # earlier build would hand setuptools stale files (an unlisted package would still ship)
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info",
                                                              "__pycache__", ".*_cache", "artifacts", "tests"))
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    if build.returncode != 0:
        offline = any(s in build.stderr for s in ("No matching distribution", "Could not find a version",
                                                  "NewConnectionError", "Temporary failure in name resolution"))
        if offline:
            pytest.skip(f"cannot build the wheel here (build requirements unavailable): {build.stderr[-300:]}")
        pytest.fail(f"pip wheel failed:\n{build.stderr[-2000:]}")
    (wheel,) = wheels.glob("gyrod-*.whl")
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / ("Scripts" if os.name == "nt" else "bin") / "python"
    inst = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert inst.returncode == 0, inst.stderr[-2000:]
    purelib = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    # dependencies from this venv; a path line is only appended to sys.path, so this venv's own
    # .pth files (the editable gyrod finder among them) are not run
    (purelib / "gyrod-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n", encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    res = subprocess.run([str(py), "-I", "-c", WHEEL_CHECK], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["outside"] == [], "imported from outside the installed wheel"
    missing = sorted(set(source_modules()) - set(report["modules"]))
    assert missing == [], f"modules of the source tree missing from the wheel: {missing}"
    script = py.parent / "gyrod"  # the console script the wheel declares
    assert script.is_file(), "the wheel installed no gyrod console script"
    cli = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=120, cwd=tmp_path, env=env)
    assert cli.returncode == 0 and "usage" in cli.stdout.lower(), cli.stderr[-2000:]
