"""gyrod.estimators.jit: kernels compiled ahead of time, loaded without numba.

* the argument guard turns every argument the compiled code was not built for into a
  TypeError (a pycc function checks nothing and would read the wrong memory);
* a library is found only for the exact source it was built from, and only when it and its
  directory belong to this user and are not writable by others;
* a real build (``gyrod kernels --build``, numba's pycc and the C compiler) and a real daemon
  replay with ``ms-fakf`` (whose kernels, in gyrod.estimators.kalman, use jit.njit) and MAVLink
  out (the HIGHRES_IMU encoder of gyrod.hotpath.mavlink_kernel): with the library the run loads
  no numba, llvmlite or scipy, its CSV output is byte-identical to the JIT run's and its
  HIGHRES_IMU messages are equal.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gyrod.estimators import jit


def _echo(*args: object) -> tuple[object, ...]:
    return args


def test_guard_passes_what_the_signature_says() -> None:
    f = jit.guarded("k", _echo, [["float64", 1], ["bool", 1], "float64", "int64", ["float64", 2]])
    a, b, p = np.zeros(3), np.ones(3, np.bool_), np.zeros((2, 2))
    got = f(a, b, np.float64(2), np.int64(3), p)
    assert got[0] is a and got[1] is b and got[4] is p
    assert type(got[2]) is float and got[2] == 2.0 and type(got[3]) is int and got[3] == 3


def test_guard_checks_every_item_of_a_tuple_argument() -> None:
    """A component's tuple (the compiled path's kernels take them): each item checked as an
    argument is, its scalars converted; a wrong array, count or type inside is refused."""
    f = jit.guarded("k", _echo, [["int64", 1], {"tuple": [["uint8", 1], "int64", "float64", ["float64", 2]]}])
    a, w, r = np.zeros(2, np.int64), np.zeros(4, np.uint8), np.zeros((3, 3))
    got = f(a, (w, np.int64(5), 1, r))
    assert got[0] is a and type(got[1]) is tuple and got[1][0] is w and got[1][3] is r
    assert type(got[1][1]) is int and type(got[1][2]) is float and got[1][2] == 1.0
    with pytest.raises(TypeError, match="argument 1: argument 0 must be a C-contiguous writeable 1-d uint8"):
        f(a, (np.zeros(4, np.int8), 5, 1.0, r))
    with pytest.raises(TypeError, match="4 arguments expected, got 3"):
        f(a, (w, 5, 1.0))
    with pytest.raises(TypeError, match="argument 1 must be a tuple, got list"):
        f(a, [w, 5, 1.0, r])


@pytest.mark.parametrize("bad", [
    np.zeros(3, np.float32),  # wrong dtype
    np.zeros(6)[::2],  # not contiguous
    np.zeros((3, 1)),  # wrong ndim
    [0.0, 0.0, 0.0],  # not an array
])
def test_guard_rejects_arrays_it_was_not_built_for(bad: object) -> None:
    f = jit.guarded("k", _echo, [["float64", 1]])
    with pytest.raises(TypeError, match="argument 0 must be a C-contiguous writeable 1-d float64 array"):
        f(bad)


def test_guard_rejects_readonly_arrays_wrong_counts_and_float_ints() -> None:
    f = jit.guarded("k", _echo, [["float64", 1], "int64"])
    ro = np.zeros(3)
    ro.flags.writeable = False
    with pytest.raises(TypeError, match="argument 0"):
        f(ro, 1)
    with pytest.raises(TypeError, match="2 arguments expected, got 1"):
        f(np.zeros(3))
    with pytest.raises(TypeError, match="argument 1 must be an integer"):
        f(np.zeros(3), 1.5)


def test_library_key_follows_the_source(tmp_path: Path) -> None:
    src = tmp_path / "mod.py"
    src.write_text("x = 1\n")
    k1 = jit.source_key(src)
    src.write_text("x = 2\n")
    assert jit.source_key(src) != k1
    assert len(k1) == 16 and int(k1, 16) >= 0


def test_library_key_follows_every_kernel_source(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A library holds copies of the kernels it calls in other modules: editing one of those
    retires it too."""
    src = tmp_path / "mod.py"
    src.write_text("x = 1\n")
    other = tmp_path / "other.py"
    other.write_text("y = 1\n")
    real = jit._module_path
    monkeypatch.setattr(jit, "_module_path", lambda name: other if name == jit.KERNEL_MODULES[-1] else real(name))
    jit._kernel_sources_digest.cache_clear()
    k1 = jit.source_key(src)
    other.write_text("y = 2\n")
    jit._kernel_sources_digest.cache_clear()
    try:
        assert jit.source_key(src) != k1
    finally:
        jit._kernel_sources_digest.cache_clear()  # the real sources again for later tests


def test_a_cached_kernel_is_compiled_again_when_another_kernel_source_changes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """numba's cache follows only a kernel's own file; the stamp makes it follow the others."""
    import importlib
    import sys

    monkeypatch.setenv(jit.KERNEL_DIR_ENV, str(tmp_path / "none"))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)  # numba caches beside the module: in tmp_path
    mod = tmp_path / "stamped_kernel.py"
    mod.write_text("from gyrod.estimators.jit import njit\n\n\n@njit(cache=True)\ndef add1(x):\n    return x + 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    other = tmp_path / "other.py"
    other.write_text("y = 1\n")
    real = jit._module_path
    monkeypatch.setattr(jit, "_module_path", lambda name: other if name == jit.KERNEL_MODULES[-1] else real(name))

    def hits_after_a_call() -> int:
        jit._kernel_sources_digest.cache_clear()
        sys.modules.pop("stamped_kernel", None)
        m = importlib.import_module("stamped_kernel")
        assert m.add1(1) == 2
        return sum(m.add1.stats.cache_hits.values())

    try:
        assert hits_after_a_call() == 0  # compiled, saved
        assert hits_after_a_call() == 1  # same sources: loaded from the cache
        other.write_text("y = 2\n")  # another kernel source changed
        assert hits_after_a_call() == 0  # flushed: compiled again
        assert hits_after_a_call() == 1
    finally:
        jit._kernel_sources_digest.cache_clear()
        sys.modules.pop("stamped_kernel", None)
    stamps = list(tmp_path.rglob("*.gyrod-key"))
    assert stamps, "no stamp written beside numba's cache"


def test_no_library_means_numba_jit(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(jit.KERNEL_DIR_ENV, str(tmp_path))
    import numba

    @jit.njit(cache=False)
    def add(a: float, b: float) -> float:
        return a + b

    assert isinstance(add, numba.core.registry.CPUDispatcher)
    assert add(1.0, 2.0) == 3.0


def _cc() -> str:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler (cc) on PATH: the ahead-of-time build cannot run here")
    return cc


def _gyrod(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyrod", *args], capture_output=True, text=True, timeout=600,
                          env=env, cwd=cwd)


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _cc()
    d = tmp_path_factory.mktemp("kernels")
    d.chmod(0o700)
    res = _gyrod(["kernels", "--build", "--dir", str(d), "--json"], dict(os.environ), d)
    assert res.returncode == 0, res.stderr[-2000:]
    status = json.loads(res.stdout.strip().splitlines()[-1])
    assert {m["module"] for m in status["modules"] if m["built"]} == set(jit.KERNEL_MODULES)
    return d


def test_built_library_runs_without_numba_and_matches_the_jit(built: Path, tmp_path: Path) -> None:
    from gyrod.lab.simulate import simulate_adxrs300
    from gyrod.replay.csvlog import write_csv_log

    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(30.0, 100.0, seed=11))
    from e2e_util import Receiver, free_udp_port

    summaries = {}
    highres = {}
    for mode in ("jit", "auto"):
        env = {**os.environ, jit.KERNEL_DIR_ENV: str(built), jit.MODE_ENV: mode}
        port = free_udp_port()
        rx = Receiver(port)
        rx.start()
        try:
            res = _gyrod(["--replay", str(log), "--speed", "max", "--warmup-s", "10", "--method", "ms-fakf", "--out",
                          f"csv:{tmp_path / mode}.csv", "--out", f"udpout:127.0.0.1:{port}", "--summary-json",
                          "--status", "off"], env, tmp_path)
            assert rx.wait_for(lambda g: len(g.highres) >= 3000, 20), "HIGHRES_IMU missing"
        finally:
            rx.stop()
        assert res.returncode == 0, res.stderr[-2000:]
        summaries[mode] = json.loads(res.stdout.strip().splitlines()[-1])
        highres[mode] = rx.got.highres
    # every sample: the 10 s warm-up's 1000 unmodelled, 2000 filtered
    assert summaries["auto"]["pipeline"]["samples_out"] == 3000
    assert summaries["auto"]["pipeline"]["unmodelled_out"] == 1000
    assert highres["auto"] == highres["jit"]  # the compiled HIGHRES_IMU encoder too
    assert {"numba", "llvmlite"} <= set(summaries["jit"]["heavy_modules"])
    assert not {"numba", "llvmlite", "scipy"} & set(summaries["auto"]["heavy_modules"])
    assert (tmp_path / "jit.csv").read_bytes() == (tmp_path / "auto.csv").read_bytes()


def test_a_library_writable_by_others_is_not_loaded(built: Path, tmp_path: Path) -> None:
    d = tmp_path / "k"
    shutil.copytree(built, d)
    d.chmod(0o700)
    code = ("import json; from gyrod.estimators import jit, kalman; "
            "print(json.dumps(jit.using_library(kalman)))")
    env = {**os.environ, jit.KERNEL_DIR_ENV: str(d)}
    ok = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0 and json.loads(ok.stdout) is True, ok.stderr
    for f in d.glob("gyrod_kernels_kalman_*.so"):
        f.chmod(0o722)
    bad = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 0 and json.loads(bad.stdout) is False, bad.stderr
    assert "not owned by this user or writable by others" in bad.stderr


_ENCODE_BOTH = """
import json, math, sys
import numpy as np
from gyrod.estimators import jit
from gyrod.hotpath import mavlink_kernel as k
from gyrod.hotpath.mavlink_host import HighresImuEncoder, named_float_names
out = {"compiled": [isinstance(f, jit.CompiledKernel) for f in (k.encode_highres_imu_block,
                                                                 k.encode_named_value_floats)]}
for key in (None, bytes(range(32))):
    enc = HighresImuEncoder(5, 200, 1, signing_key=key, link_id=2, timestamp=2**40, seq=253)
    frames, _ = enc.encode(np.arange(3, dtype=np.int64) * 1000, np.full((3, 3), 0.25))
    names = named_float_names(["bias_x", "vib_hz_z", "0123456789"])
    n, bad = enc.encode_named_floats(names, np.array([0.125, math.nan, -3e38]), 2**32 + 9)
    out[str(key is not None)] = [frames.hex(), enc.named_out[:n].tobytes().hex(), bad, enc.seq, enc.timestamp]
print(json.dumps(out))
"""


def test_built_named_float_encoder_runs_compiled_and_matches_the_jit(built: Path) -> None:
    """The NAMED_VALUE_FLOAT kernel is in the library (prepare() compiled it for the types the
    host passes) and gives the JIT's bytes, on the HIGHRES_IMU encoder's sequence."""
    got = {}
    for mode in ("jit", "auto"):
        env = {**os.environ, jit.KERNEL_DIR_ENV: str(built), jit.MODE_ENV: mode}
        res = subprocess.run([sys.executable, "-c", _ENCODE_BOTH], capture_output=True, text=True, env=env,
                             timeout=300)
        assert res.returncode == 0, res.stderr[-2000:]
        got[mode] = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["jit"]["compiled"] == [False, False] and got["auto"]["compiled"] == [True, True]
    assert got["jit"] == {**got["auto"], "compiled": [False, False]}
    assert got["auto"]["True"][3] == (253 + 6) % 256
