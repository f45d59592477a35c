"""``gyrod bench --e2e``: the daemon end to end, next to a bare forwarder at the same rate.

Setup per rate (250, 1,000, 4,000 Hz): a pseudo-terminal stands in for the sampler board;
this process writes 3-axis binary frames into it at the rate (sampler time = write time),
``gyrod --port <pty> --out udpout:127.0.0.1:P`` runs as a child process, and this process
receives its HIGHRES_IMU on 127.0.0.1:P.

* latency: wall time from a frame written to its HIGHRES_IMU received (p50, p99), matched by
  ``time_usec`` (the frame's sampler time);
* CPU per sample: the daemon process's utime + stime (``/proc/PID/stat``) over the measured
  window, divided by the samples received (after warm-up);
* reference 1: a bare pymavlink forwarder written here (receive one HIGHRES_IMU with
  ``recv_msg``, re-send it), driven with HIGHRES_IMU at the same rate: the floor of one
  wake-up per message on this machine;
* the floor (no target): a bare Python relay in the daemon's place (``bench_floor``,
  :mod:`gyrod.lab.relay_floor`), what one Python wake-up per frame costs here at least;
* reference 2, when MAVProxy is installed (``pip install 'gyrod[bench]'``): MAVProxy routing
  the same HIGHRES_IMU stream UDP -> UDP, run as lean as it goes (``mavproxy_router_command``:
  no modules beyond ``link``, no tlog); skipped with the reason otherwise.

Both references: CPU (utime + stime, whole process) per HIGHRES_IMU received over the same
``MEASURE_S`` window after 1 s of warm-up.  The result names the machine (``machine``: CPU
model, cores, Python, load average) and each target's verdict (``judge``); ``report_lines``
prints it as a table.
"""

from __future__ import annotations

import importlib.util
import os
import platform
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import tty
from typing import Any

import numpy as np

from gyrod.console import err
from gyrod.drivers.adxrs300 import AdcModel, encode_binary_many

RATES_HZ = (250, 1000, 4000)
MEASURE_S = 5.0
WARMUP_S = 2.0
HIGHRES_IMU_ID = 105
CLK_TCK = os.sysconf("SC_CLK_TCK")
TARGET_FORWARDER_RATIO = 1.0
TARGET_MAVPROXY_RATIO = 0.5
TARGET_P99_US = 2000.0
CPU_TARGET_RATES_HZ = (250, 1000)
#: MAVLink in (``gyrod --mavlink udpin:``, RAW_IMU in, HIGHRES_IMU out): the rates measured and
#: the target, CPU per sample against the bare forwarder's per message in the same run
MAVLINK_RATES_HZ = (250, 1000)
TARGET_MAVLINK_FORWARDER_RATIO = 0.5

FORWARDER = r"""
import os, sys
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
src = mavutil.mavlink_connection(sys.argv[1])
dst = mavutil.mavlink_connection(sys.argv[2], source_system=1, source_component=200)
sys.stdout.write("ready\n"); sys.stdout.flush()
while True:
    m = src.recv_msg()
    if m is None:
        src.select(1.0)
        continue
    if m.get_type() == "HIGHRES_IMU":
        dst.mav.send(m)
"""


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Arrivals(threading.Thread):
    """Receives on its own thread, so each datagram is timed when it lands (blocking recv),
    not when the writer next looks."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.times: dict[int, float] = {}
        self._done = threading.Event()

    def run(self) -> None:
        while not self._done.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            _parse(data, time.perf_counter(), self.times)

    def close(self) -> None:
        self._done.set()
        self.join(timeout=2)
        self.sock.close()


def _parse(data: bytes, now: float, arrivals: dict[int, float]) -> None:
    """Record the arrival time of every HIGHRES_IMU in a datagram, by time_usec (MAVLink 2)."""
    i = 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        length = data[i + 1]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        if msgid == HIGHRES_IMU_ID:
            arrivals.setdefault(struct.unpack_from("<Q", data, i + 10)[0], now)
        i += 12 + length + (13 if data[i + 2] & 1 else 0)


def _pace(rate_hz: int, seconds: float, emit: Any) -> None:
    """Call ``emit(k, n)`` to write n samples starting at index k, at ``rate_hz`` (bursts of
    at most 1 ms of samples)."""
    burst = max(1, rate_hz // 1000)
    period = burst / rate_hz
    n_total = int(seconds * rate_hz)
    start = time.perf_counter()
    k = 0
    while k < n_total:
        deadline = start + (k // burst) * period
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        emit(k, burst)
        k += burst


def _measured_window(pid: int, rate_hz: int, measure_s: float, emit: Any,
                     written: dict[int, float]) -> tuple[float, int]:
    """Drive ``emit`` through the warm-up (``WARMUP_S`` + 1 s) and then the measured window of
    ``measure_s``: the process ``pid``'s CPU seconds over the window (and 0.5 s for its last
    samples to arrive), and how many samples ``written`` held when the window began."""
    n_warm = int((WARMUP_S + 1.0) * rate_hz)
    _pace(rate_hz, WARMUP_S + 1.0, emit)
    cpu0 = _cpu_s(pid)
    written_before = len(written)
    _pace(rate_hz, measure_s, lambda k, n: emit(k + n_warm, n))
    time.sleep(0.5)
    return _cpu_s(pid) - cpu0, written_before


def _daemon_row(rate_hz: int, measure_s: float, cpu_s: float, written: dict[int, float], written_before: int,
                arrivals: dict[int, float], stderr: str) -> dict[str, float]:
    """A daemon's row from its measured window: latency p50 / p99 (us) of the window's samples
    that arrived (matched by time), CPU us per sample received, samples received and sent;
    RuntimeError (with the end of the daemon's stderr) when none arrived."""
    measured = [t for t in list(written)[written_before:] if t in arrivals]
    if not measured:
        raise RuntimeError(f"no HIGHRES_IMU received from the daemon at {rate_hz} Hz: {stderr[-500:]}")
    lat = np.array([arrivals[t] - written[t] for t in measured]) * 1e6
    n = len(measured)  # the window's samples only, not the warm-up's still in flight
    return {"rate_hz": float(rate_hz), "latency_p50_us": float(np.percentile(lat, 50)),
            "latency_p99_us": float(np.percentile(lat, 99)), "cpu_us_per_sample": cpu_s * 1e6 / n,
            "received": float(n), "sent": float(int(measure_s * rate_hz))}


def bench_daemon(rate_hz: int, method: str = "ms-rate",
                 python: tuple[str, ...] = (sys.executable,), measure_s: float = MEASURE_S,
                 module: str = "gyrod") -> dict[str, float]:
    """The daemon at ``rate_hz`` over a ``measure_s`` window after warm-up: latency p50/p99 (us),
    CPU us per 3-axis sample received; ``python`` is the interpreter command (add cProfile to
    profile it), ``module`` what it runs with the daemon's arguments (``bench_floor``)."""
    port = _free_port()
    rx = _Arrivals(port)
    rx.start()
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    proc = subprocess.Popen(
        [*python, "-m", module, "--port", path, "--out", f"udpout:127.0.0.1:{port}", "--warmup-s",
         str(WARMUP_S), "--method", method, "--status", "off", "--refit-s", "1e6"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    adc = AdcModel()
    rng = np.random.default_rng(1)
    written: dict[int, float] = {}
    arrivals = rx.times
    t0_us = 1_000_000
    try:
        time.sleep(3.0)  # let the daemon start, compile and open the port

        def emit(k: int, n: int) -> None:
            idx = np.arange(k, k + n)
            t_us = t0_us + (idx * 1_000_000) // rate_hz
            counts = adc.rate_to_counts(rng.normal(0.0, 0.005, (n, 3)))
            os.write(master, encode_binary_many(idx, t_us, counts, np.full(n, 2048)))
            now = time.perf_counter()
            for t in t_us.tolist():
                written[t] = now

        cpu_s, written_before = _measured_window(proc.pid, rate_hz, measure_s, emit, written)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=30)
        os.close(master)
        os.close(slave)
        rx.close()
    return _daemon_row(rate_hz, measure_s, cpu_s, written, written_before, arrivals, stderr)


def machine(cpuinfo: str | None = None) -> dict[str, Any]:
    """Where the figures were measured: CPU model (``/proc/cpuinfo``'s ``model name``, or its
    ``Hardware``/``cpu model``/``Processor`` line on ARM and MIPS), the board (its ``Model`` line,
    e.g. a Raspberry Pi's; None where absent), logical cores (``os.cpu_count``), the cores this
    process may run on (affinity), the first ``cpu MHz`` (None where absent), whether the kernel
    runs under a hypervisor (the ``hypervisor`` CPU flag), Python version, kernel, and the
    1/5/15-minute load average now.

    ``cpuinfo``: that file's text (None: read it here).  ``cpu_model`` is never empty
    (``platform.processor()`` or ``"unknown"`` as the last resort)."""
    info = cpuinfo
    if info is None:
        try:
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
                info = f.read()
        except OSError:
            info = ""
    fields: dict[str, str] = {}
    for line in info.splitlines():
        name, sep, value = line.partition(":")
        if sep and value.strip():
            fields.setdefault(name.strip(), value.strip())  # the first CPU's
    model = next((fields[k] for k in ("model name", "Hardware", "cpu model", "Processor") if k in fields), "")
    try:
        mhz: float | None = round(float(fields["cpu MHz"]), 0)
    except (KeyError, ValueError):
        mhz = None
    load_1, load_5, load_15 = os.getloadavg()
    return {"cpu_model": model or platform.processor() or "unknown",
            "logical_cores": int(os.cpu_count() or 1),
            "usable_cores": len(os.sched_getaffinity(0)),
            "board": fields.get("Model"), "cpu_mhz": mhz,
            "virtual_machine": "hypervisor" in fields.get("flags", "").split(),
            "python": platform.python_version(),
            "kernel": platform.release(),
            "load_avg_start": [round(load_1, 2), round(load_5, 2), round(load_15, 2)]}


def mavproxy_launcher() -> list[str] | None:
    """How to start MAVProxy: ``startup_bench.mavproxy_command`` (``mavproxy.py`` on PATH or
    beside this interpreter), else ``python -m MAVProxy.mavproxy`` when the package is importable
    (the script is that module); None when MAVProxy is not installed."""
    from gyrod.lab.startup_bench import mavproxy_command  # noqa: PLC0415

    mp = mavproxy_command()
    if mp is None and importlib.util.find_spec("MAVProxy") is not None:
        mp = [sys.executable, "-m", "MAVProxy.mavproxy"]
    return mp


def mavproxy_router_command(p_in: int | str, p_out: int | str, state_dir: str) -> list[str] | None:
    """MAVProxy as a plain router from UDP ``p_in`` to ``p_out`` (None when not installed).

    Kept minimal, i.e. as cheap as MAVProxy gets: ``--default-modules=`` (only the ``link`` module
    MAVProxy always loads; no log, param, wp, terrain, ...), ``--no-state`` (no tlog written),
    ``--daemon --non-interactive`` (no shell), default dialect and select timeout (10 ms)."""
    mp = mavproxy_launcher()
    if mp is None:
        return None
    return [*mp, f"--master=udpin:127.0.0.1:{p_in}", f"--out=udpout:127.0.0.1:{p_out}", "--daemon",
            "--non-interactive", "--no-state", "--default-modules=", f"--state-basedir={state_dir}"]


MAVPROXY_SKIPPED = "skipped: MAVProxy not installed (pip install 'gyrod[bench]')"


def _bench_router(cmd: list[str], p_in: int, p_out: int, rate_hz: int, measure_s: float,
                  cwd: str | None = None, ready_timeout_s: float = 60.0) -> dict[str, float]:
    """A MAVLink router child (``cmd``: receives on UDP ``p_in``, sends to ``p_out``) driven
    with HIGHRES_IMU at ``rate_hz``: its CPU (utime + stime of the whole process, all threads) per HIGHRES_IMU
    received on the far side, over ``measure_s`` seconds after 1 s of warm-up.

    Ready when a probe message (one every 50 ms) comes through; the probes and the warm-up are
    outside the window.  ``received`` / ``sent`` say whether the router kept up."""
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415

    rx = _Arrivals(p_out)
    rx.start()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, cwd=cwd)
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    arrivals = rx.times
    t0_us = 1_000_000

    def send(t_us: int) -> None:
        msg = enc.highres_imu_encode(t_us, 0, 0, 0, 0.001, 0.002, 0.003, 0, 0, 0, 0, 0, 0, 25.0, 0x38)
        tx.sendto(msg.pack(enc), ("127.0.0.1", p_in))

    def emit(k: int, n: int) -> None:
        for i in range(k, k + n):
            send(t0_us + i)

    try:
        t_start = time.perf_counter()
        probe = 1
        while not arrivals:
            if proc.poll() is not None or time.perf_counter() - t_start > ready_timeout_s:
                raise RuntimeError(f"{cmd[0]} passed nothing on: {proc.stderr.read()[-500:] if proc.stderr else ''}")
            send(probe)
            probe += 1
            time.sleep(0.05)
        _pace(rate_hz, 1.0, emit)
        cpu0 = _cpu_s(proc.pid)
        _pace(rate_hz, measure_s, lambda k, n: emit(k + rate_hz, n))
        time.sleep(0.3)
        cpu1 = _cpu_s(proc.pid)
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        tx.close()
        rx.close()
    n_sent = int(measure_s * rate_hz)
    first_us = t0_us + rate_hz  # the window's messages, not the warm-up's still in flight
    n = sum(1 for t in list(arrivals) if first_us <= t < first_us + n_sent)
    return {"rate_hz": float(rate_hz), "cpu_us_per_message": (cpu1 - cpu0) * 1e6 / max(n, 1),
            "received": float(n), "sent": float(n_sent)}


def bench_forwarder(rate_hz: int, measure_s: float = MEASURE_S) -> dict[str, float]:
    """The bare pymavlink forwarder (``FORWARDER``) at ``rate_hz``: CPU us per message received
    (see ``_bench_router``)."""
    p_in, p_out = _free_port(), _free_port()
    return _bench_router([sys.executable, "-c", FORWARDER, f"udpin:127.0.0.1:{p_in}", f"udpout:127.0.0.1:{p_out}"],
                         p_in, p_out, rate_hz, measure_s)


def bench_floor(rate_hz: int, measure_s: float = MEASURE_S) -> dict[str, float]:
    """The floor of a Python serial -> UDP relay (:mod:`gyrod.lab.relay_floor`: select, readv,
    one send per frame, nothing decoded or filtered) in the daemon's place at ``rate_hz``:
    ``bench_daemon``'s figures."""
    return bench_daemon(rate_hz, measure_s=measure_s, module="gyrod.lab.relay_floor")


def bench_mavproxy(rate_hz: int, measure_s: float = MEASURE_S) -> dict[str, float] | None:
    """MAVProxy routing the same HIGHRES_IMU stream (``mavproxy_router_command``) at ``rate_hz``:
    CPU us per message received; None when MAVProxy is not installed."""
    p_in, p_out = _free_port(), _free_port()
    with tempfile.TemporaryDirectory(prefix="gyrod-e2e-mavproxy-") as tmp:
        cmd = mavproxy_router_command(p_in, p_out, tmp)
        if cmd is None:
            return None
        return _bench_router(cmd, p_in, p_out, rate_hz, measure_s, cwd=tmp)


def _verdict(value: float | None, target: float | None, strict: bool = False) -> str:
    """"met" when ``value <= target`` (``value < target`` when ``strict``), else "MISSED";
    "n/a" when there is no target or no value."""
    if value is None or target is None:
        return "n/a"
    return "met" if (value < target if strict else value <= target) else "MISSED"


def _time_usec(k: int, rate_hz: int) -> int:
    """Sample k's time_usec."""
    return 1_000_000 + (k * 1_000_000) // rate_hz


def _frames(n: int, rate_hz: int, telemetry: int) -> list[list[bytes]]:
    """Per sample, a RAW_IMU frame (MAVLink 2) of a still gyro with noise, ``rate_hz`` apart in
    time_usec, then ``telemetry`` other messages (ATTITUDE, VFR_HUD, SCALED_PRESSURE in turn, as
    a flight controller streams them beside the IMU), each its own datagram."""
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415 (pymavlink only for this bench)

    rng = np.random.default_rng(3)
    enc = mav.mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.WIRE_PROTOCOL_VERSION = "2.0"
    gyro = np.round(rng.normal(0.0, 5.0, (n, 3))).astype(int)  # mrad/s
    out = []
    for k in range(n):
        ms = k * 1000 // rate_hz
        msgs = [enc.raw_imu_encode(_time_usec(k, rate_hz), 0, 0, 1000, *map(int, gyro[k]),
                                   0, 0, 0, 0, 3000)]
        others = (enc.attitude_encode(ms, 0.01, -0.02, 1.5, 0.0, 0.0, 0.0),
                  enc.vfr_hud_encode(0.0, 0.0, 90, 0, 12.5, 0.0),
                  enc.scaled_pressure_encode(ms, 1013.2, 0.0, 2500))
        msgs += [others[j % 3] for j in range(telemetry)]
        out.append([bytes(m.pack(enc)) for m in msgs])
    return out


def bench_mavlink(rate_hz: int, measure_s: float = MEASURE_S, python_parser: bool = False,
                  telemetry: int = 0) -> dict[str, float]:
    """``gyrod --mavlink udpin:... --out udpout:...`` fed RAW_IMU datagrams at ``rate_hz``
    (``telemetry`` other messages per sample): CPU us per HIGHRES_IMU received over
    ``measure_s`` (utime + stime of the whole process), latency p50 / p99 (us) from a RAW_IMU
    sent to its HIGHRES_IMU received (matched by time_usec), the samples received and sent in
    the window: the keys of :func:`bench_daemon`.  ``python_parser``: the daemon on pymavlink's
    parsing chain (the reference of ``python -m gyrod.lab.mavlink_in_bench``)."""
    p_in, p_out = _free_port(), _free_port()
    rx = _Arrivals(p_out)
    rx.start()
    cmd = [sys.executable, "-m", "gyrod.lab.mavlink_in_bench", "--daemon", *(["--python-parser"] if python_parser
                                                                          else []),
           "--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}", "--warmup-s",
           str(WARMUP_S), "--status", "off", "--refit-s", "1e6"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    n_warm = int((WARMUP_S + 1.0) * rate_hz)
    frames = _frames(n_warm + int(measure_s * rate_hz), rate_hz, telemetry)
    written: dict[int, float] = {}
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        time.sleep(3.0)  # the daemon starts, loads its kernels and binds the port

        def emit(k: int, n: int) -> None:
            for j, sample in enumerate(frames[k : k + n]):
                for f in sample:
                    tx.sendto(f, ("127.0.0.1", p_in))
                written[_time_usec(k + j, rate_hz)] = time.perf_counter()

        cpu_s, written_before = _measured_window(proc.pid, rate_hz, measure_s, emit, written)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=30)
        tx.close()
        rx.close()
    return _daemon_row(rate_hz, measure_s, cpu_s, written, written_before, rx.times, stderr)


def judge(row: dict[str, Any], rate_hz: int, forwarder_target: float = TARGET_FORWARDER_RATIO) -> dict[str, Any]:
    """Add the ratios and the verdicts to one rate's row (keys of ``bench_e2e``).

    Targets (docs/hotpath.md): gyrod CPU per 3-axis sample <= ``TARGET_FORWARDER_RATIO`` x the
    forwarder's per message and <= ``TARGET_MAVPROXY_RATIO`` x MAVProxy's, both at the rates in
    ``CPU_TARGET_RATES_HZ`` (elsewhere the ratio is shown, verdict "n/a"); latency p99 <
    ``TARGET_P99_US`` at every rate.  ``forwarder_target``: the forwarder ratio's target
    (MAVLink in: ``TARGET_MAVLINK_FORWARDER_RATIO``)."""
    cpu_rate = rate_hz in CPU_TARGET_RATES_HZ
    row["forwarder_ratio"] = row["cpu_us_per_sample"] / row["forwarder_cpu_us_per_message"]
    mp = row.get("mavproxy_cpu_us_per_message")
    row["mavproxy_ratio"] = None if mp is None else row["cpu_us_per_sample"] / mp
    row["forwarder_ratio_verdict"] = _verdict(row["forwarder_ratio"], forwarder_target if cpu_rate else None)
    row["mavproxy_ratio_verdict"] = _verdict(row["mavproxy_ratio"], TARGET_MAVPROXY_RATIO if cpu_rate else None)
    row["p99_verdict"] = _verdict(row["latency_p99_us"], TARGET_P99_US, strict=True)
    return row


def bench_e2e(progress: bool = True, rates_hz: tuple[int, ...] = RATES_HZ,
              with_mavproxy: bool = True, mavlink_rates_hz: tuple[int, ...] = MAVLINK_RATES_HZ) -> dict[str, Any]:
    """At each rate: the daemon (``bench_daemon``), the bare forwarder and, when installed,
    MAVProxy, each over the same ``MEASURE_S`` window; the machine, the ratios and verdicts.
    Then MAVLink in at each of ``mavlink_rates_hz`` (``bench_mavlink``) beside the forwarder
    measured again (target ``TARGET_MAVLINK_FORWARDER_RATIO``), as rows ``"mavlink_<rate>hz"``.

    Returns ``{"machine": machine(), "mavproxy": how it was run or MAVPROXY_SKIPPED,
    "<rate>hz": row, ...}`` with each row as ``bench_daemon``'s plus
    ``forwarder_cpu_us_per_message``, ``forwarder_received``, ``mavproxy_cpu_us_per_message``
    and ``mavproxy_received`` (None when skipped), and ``judge``'s keys."""
    res: dict[str, Any] = {"machine": machine()}
    have_mavproxy = with_mavproxy and mavproxy_launcher() is not None
    res["mavproxy"] = (" ".join(mavproxy_router_command("P", "Q", "TMPDIR") or []) if have_mavproxy
                       else MAVPROXY_SKIPPED)
    for rate in rates_hz:
        if progress:
            refs = "bare pymavlink forwarder" + (", MAVProxy" if have_mavproxy else "")
            err(f"gyrod bench --e2e: {rate} Hz, daemon then {refs} ({MEASURE_S:.0f} s windows)")
        row: dict[str, Any] = dict(bench_daemon(rate))
        f = bench_forwarder(rate)
        row["forwarder_cpu_us_per_message"] = f["cpu_us_per_message"]
        row["forwarder_received"] = f["received"]
        m = bench_mavproxy(rate) if have_mavproxy else None
        row["mavproxy_cpu_us_per_message"] = None if m is None else m["cpu_us_per_message"]
        row["mavproxy_received"] = None if m is None else m["received"]
        row["floor_cpu_us_per_sample"] = bench_floor(rate)["cpu_us_per_sample"]
        res[f"{rate}hz"] = judge(row, rate)
    for rate in mavlink_rates_hz:
        if progress:
            err(f"gyrod bench --e2e: MAVLink in at {rate} Hz, daemon then bare pymavlink forwarder "
                f"({MEASURE_S:.0f} s windows)")
        row = dict(bench_mavlink(rate))
        f = bench_forwarder(rate)
        row["forwarder_cpu_us_per_message"] = f["cpu_us_per_message"]
        row["forwarder_received"] = f["received"]
        row["mavproxy_cpu_us_per_message"] = row["mavproxy_received"] = None  # the target is the forwarder's
        row["floor_cpu_us_per_sample"] = None
        res[f"mavlink_{rate}hz"] = judge(row, rate, TARGET_MAVLINK_FORWARDER_RATIO)
    load_1, load_5, load_15 = os.getloadavg()
    res["machine"]["load_avg_end"] = [round(load_1, 2), round(load_5, 2), round(load_15, 2)]
    return res


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def report_lines(res: dict[str, Any]) -> list[str]:
    """``bench_e2e``'s result as the table ``gyrod bench --e2e`` prints: the machine, then one
    line per rate (CPU in us, latency in ms) with each target's verdict."""
    m = res["machine"]
    mhz = "" if m["cpu_mhz"] is None else f" {m['cpu_mhz']:.0f} MHz"
    vm = " (virtual machine)" if m["virtual_machine"] else ""
    board = "" if m["board"] is None else f"{m['board']}: "
    lines = [f"e2e machine  {board}{m['cpu_model']}{mhz}{vm}, {m['logical_cores']} logical cores "
             f"({m['usable_cores']} usable), Python {m['python']}, Linux {m['kernel']}, load average at start "
             + "/".join(f"{v:.2f}" for v in m["load_avg_start"])
             + (" (end " + "/".join(f"{v:.2f}" for v in m["load_avg_end"]) + ")" if "load_avg_end" in m else ""),
             f"e2e MAVProxy {res['mavproxy']}",
             f"{'rate':>9s} {'gyrod':>9s} {'fwd':>7s} {'ratio':>6s} {'<=1.0':>6s} {'MAVProxy':>8s} {'ratio':>6s} "
             f"{'<=0.5':>6s} {'p50':>6s} {'p99':>6s} {'<2ms':>6s}  received gyrod/fwd/MAVProxy",
             f"{'Hz':>9s} {'us/smp':>9s} {'us/msg':>7s} {'':>6s} {'':>6s} {'us/msg':>8s} {'':>6s} {'':>6s} "
             f"{'ms':>6s} {'ms':>6s}"]
    for key, r in res.items():
        if not key.endswith("hz"):
            continue
        received = "/".join(_num(v, ".0f") for v in (r["received"], r["forwarder_received"], r["mavproxy_received"]))
        rate = f"{'mav ' if key.startswith('mavlink_') else ''}{r['rate_hz']:.0f}"
        lines.append(
            f"{rate:>9s} {r['cpu_us_per_sample']:9.0f} {r['forwarder_cpu_us_per_message']:7.0f} "
            f"{r['forwarder_ratio']:6.2f} {r['forwarder_ratio_verdict']:>6s} "
            f"{_num(r['mavproxy_cpu_us_per_message'], '.0f'):>8s} {_num(r['mavproxy_ratio'], '.2f'):>6s} "
            f"{r['mavproxy_ratio_verdict']:>6s} {r['latency_p50_us'] / 1e3:6.2f} {r['latency_p99_us'] / 1e3:6.2f} "
            f"{r['p99_verdict']:>6s}  {received} of {r['sent']:.0f}")
    floors = [(r["rate_hz"], r["cpu_us_per_sample"], r["floor_cpu_us_per_sample"]) for k, r in res.items()
              if k.endswith("hz") and r.get("floor_cpu_us_per_sample") is not None]
    if floors:
        lines.append("e2e floor    a Python relay in gyrod's place (select + readv + one send per frame, nothing "
                     "decoded or filtered: gyrod.lab.relay_floor), us/sample: "
                     + ", ".join(f"{h:.0f} Hz {f:.0f} (gyrod +{g - f:.0f})" for h, g, f in floors))
    lines.append("CPU targets at " + " and ".join(f"{h:,} Hz" for h in CPU_TARGET_RATES_HZ)
                 + " (docs/hotpath.md); n/a: no target at that rate or no reference; mav: MAVLink in "
                 f"(RAW_IMU over UDP), its forwarder target <= {TARGET_MAVLINK_FORWARDER_RATIO}")
    return lines
