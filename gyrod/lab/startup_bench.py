"""``gyrod bench --startup``: what a restart costs on a small board, next to MAVProxy.

Every figure is one real ``gyrod`` process (``sys.executable -m gyrod``), measured from outside:

* **start -> first HIGHRES_IMU**: a flight controller is already streaming RAW_IMU (this process
  sends 100 Hz over loopback UDP, as when systemd restarts gyrod mid-mission); the clock starts
  just before the process is spawned and stops when its first HIGHRES_IMU lands on the
  ground-station socket here.  Run with ``--state-file`` holding a matching saved state (made
  first by a replay of a simulated log, which also warms the compiled-kernel cache), so the
  daemon is ACTIVE from its first sample;
* **resident memory** (peak RSS since exec: ``VmHWM``, which gyrod reports as ``peak_rss_mb`` in
  its ``--summary-json``; ``ru_maxrss`` would count this large process's memory, inherited at
  the fork) of that run, of an idle ``gyrod --mavlink`` (no input, 3 s, then SIGINT: the issue's
  measurement) and of a replay of 20 s of 100 Hz data (``--warmup-s 10``: identified and
  filtered);
* references in the same run: the bare interpreter with numpy (the floor of any numpy daemon)
  and, when installed (``pip install 'gyrod[bench]'``), MAVProxy idle on a UDP master for 3 s.
"""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from gyrod.console import err

HIGHRES_IMU_ID = 105
RATE_HZ = 100
IDLE_S = 3.0
TARGET_RSS_MB = 150.0
TARGET_START_S = 1.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _vm_hwm_mb(pid: int) -> float:
    """Peak resident memory of a running process since its exec (MB)."""
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmHWM for process {pid}")


def _gyrod(*args: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "gyrod", *args, "--summary-json", "--status", "off"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen[str], sig: int | None, timeout_s: float = 300.0) -> dict[str, Any]:
    """Stop ``proc`` with ``sig`` (None: let it end) and return its exit summary."""
    if sig is not None and proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, errs = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, errs = proc.communicate()
    lines = out.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"gyrod exited with {proc.returncode}: {errs.strip()[-500:]}")
    summary: dict[str, Any] = json.loads(lines[-1])
    return summary


class _FirstImu(threading.Thread):
    """A ground-station socket noting when the first HIGHRES_IMU (MAVLink 2) arrives."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.first: float | None = None
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set() and self.first is None:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            if len(data) >= 10 and data[0] == 0xFD and (data[7] | data[8] << 8 | data[9] << 16) == HIGHRES_IMU_ID:
                self.first = time.perf_counter()

    def close(self) -> None:
        self._done.set()
        self.join(timeout=2)
        self.sock.close()


class _FlightController(threading.Thread):
    """RAW_IMU at ``RATE_HZ`` (mrad/s, white noise) to 127.0.0.1:port until closed."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        from gyrod.mavlink import dialect as mav  # noqa: PLC0415

        self.enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self._done = threading.Event()

    def run(self) -> None:
        rng = np.random.default_rng(14)
        start = time.perf_counter()
        k = 0
        while not self._done.is_set():
            delay = start + k / RATE_HZ - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            gx, gy, gz = (int(v) for v in np.round(rng.normal(0.0, 1.7, 3)))  # ~0.1 deg/s noise
            msg = self.enc.raw_imu_encode(1_000_000 + k * 10_000, 0, 0, 1000, gx, gy, gz, 0, 0, 0)
            try:
                self.sock.sendto(msg.pack(self.enc), self.addr)
            except OSError:
                pass  # nobody listening yet: a flight controller does not care either
            k += 1

    def close(self) -> None:
        self._done.set()
        self.join(timeout=2)
        self.sock.close()


def _mavproxy_idle_rss(cmd: list[str], cwd: Path) -> float:
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(IDLE_S)
        return _vm_hwm_mb(proc.pid)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


NUMPY_ALONE = ("import time; t = time.perf_counter(); import numpy; dt = time.perf_counter() - t\n"
               "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]\n"
               "print(dt, int(hwm) / 1024.0)")


def mavproxy_command() -> list[str] | None:
    """How to start MAVProxy here (None when it is not installed)."""
    exe = shutil.which("mavproxy.py")
    if exe is not None:
        return [exe]
    beside = Path(sys.executable).with_name("mavproxy.py")
    return [sys.executable, str(beside)] if beside.is_file() else None


def bench_startup(progress: bool = True) -> dict[str, Any]:
    """Every figure of the module docstring (seconds, MB); ``mavproxy_idle_rss_mb`` is None
    when MAVProxy is not installed."""
    from gyrod.lab.simulate import simulate_adxrs300  # noqa: PLC0415
    from gyrod.replay.csvlog import write_csv_log  # noqa: PLC0415

    res: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="gyrod-startup-") as tmp:
        d = Path(tmp)
        log = d / "sim20.csv"
        write_csv_log(log, simulate_adxrs300(20.0, float(RATE_HZ), seed=14))
        state = d / "state.json"
        sink = f"udpout:127.0.0.1:{_free_port()}"
        if progress:
            err("gyrod bench --startup: saved state and kernel cache from a 20 s replay ...")
        # the first replay makes the saved state and warms the compiled-kernel cache
        _finish(_gyrod("--replay", str(log), "--speed", "max", "--warmup-s", "10", "--out", sink,
                       "--state-file", str(state), cwd=d), None)
        if not state.is_file():
            raise RuntimeError("the replay wrote no saved state")
        t = time.perf_counter()  # the second: warm cache, the figure the issue asks for
        summary = _finish(_gyrod("--replay", str(log), "--speed", "max", "--warmup-s", "10", "--out", sink,
                                 cwd=d), None)
        res["replay_20s_wall_s"] = time.perf_counter() - t
        res["replay_20s_rss_mb"] = summary["peak_rss_mb"]
        res["replay_20s_heavy_modules"] = summary["heavy_modules"]
        if progress:
            err("gyrod bench --startup: restart into a streaming flight controller ...")
        p_in, p_out = _free_port(), _free_port()
        gs = _FirstImu(p_out)
        gs.start()
        fc = _FlightController(p_in)
        fc.start()
        time.sleep(0.3)  # the stream is running before gyrod starts
        try:
            t0 = time.perf_counter()
            proc = _gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}",
                          "--state-file", str(state), cwd=d)
            while gs.first is None and time.perf_counter() - t0 < 60 and proc.poll() is None:
                time.sleep(0.002)
            first = gs.first
            time.sleep(1.0)
            summary = _finish(proc, signal.SIGTERM)
        finally:
            fc.close()
            gs.close()
        if first is None:
            raise RuntimeError("the MAVLink daemon sent no HIGHRES_IMU within 60 s")
        if summary["warmup"]["source"] != "saved":
            raise RuntimeError(f"the restarted daemon did not start from the saved state: {summary['warmup']}")
        res["start_to_first_highres_imu_s"] = first - t0
        res["streaming_rss_mb"] = summary["peak_rss_mb"]
        res["streaming_heavy_modules"] = summary["heavy_modules"]
        if progress:
            err("gyrod bench --startup: idle daemon, bare numpy, MAVProxy ...")
        proc = _gyrod("--mavlink", f"udpin:127.0.0.1:{_free_port()}", "--out", sink, cwd=d)
        time.sleep(IDLE_S)
        summary = _finish(proc, signal.SIGINT)
        res["idle_mavlink_rss_mb"] = summary["peak_rss_mb"]
        res["idle_heavy_modules"] = summary["heavy_modules"]
        t = time.perf_counter()
        alone = subprocess.run([sys.executable, "-c", NUMPY_ALONE], capture_output=True, text=True, check=True)
        res["numpy_alone_process_s"] = time.perf_counter() - t
        res["numpy_alone_rss_mb"] = float(alone.stdout.split()[1])
        mp = mavproxy_command()
        res["mavproxy_idle_rss_mb"] = None if mp is None else _mavproxy_idle_rss(
            [*mp, f"--master=udpin:127.0.0.1:{_free_port()}", "--daemon", "--non-interactive",
             f"--state-basedir={d / 'mavproxy'}"], d)
    return res


def report_lines(res: dict[str, Any]) -> list[str]:
    """The figures as printed by ``gyrod bench --startup``, each with its target and reference."""
    mp = res["mavproxy_idle_rss_mb"]
    ref = (f"MAVProxy idle on a UDP master {mp:.0f} MB" if mp is not None
           else "MAVProxy not installed (pip install 'gyrod[bench]' to compare)")
    return [
        f"startup      process start -> first HIGHRES_IMU {res['start_to_first_highres_imu_s']:.2f} s "
        f"(warm cache, saved state; target <= {TARGET_START_S:.1f} s); python -c 'import numpy', start to "
        f"exit: {res['numpy_alone_process_s']:.2f} s",
        f"memory       idle gyrod --mavlink {res['idle_mavlink_rss_mb']:.0f} MB, streaming 100 Hz "
        f"{res['streaming_rss_mb']:.0f} MB, 20 s replay {res['replay_20s_rss_mb']:.0f} MB "
        f"({res['replay_20s_wall_s']:.2f} s) (target <= {TARGET_RSS_MB:.0f} MB); {ref}; "
        f"numpy alone {res['numpy_alone_rss_mb']:.0f} MB",
        "heavy modules loaded: idle " + (", ".join(res["idle_heavy_modules"]) or "none") + "; 20 s replay "
        + (", ".join(res["replay_20s_heavy_modules"]) or "none"),
    ]
