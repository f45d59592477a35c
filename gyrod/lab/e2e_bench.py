"""``gyrod bench --e2e``: the daemon end to end, next to a bare forwarder at the same rate.

Setup per rate (250, 1,000, 4,000 Hz): a pseudo-terminal stands in for the sampler board;
this process writes 3-axis binary frames into it at the rate (sampler time = write time),
``gyrod --port <pty> --out udpout:127.0.0.1:P`` runs as a child process, and this process
receives its HIGHRES_IMU on 127.0.0.1:P.

* latency: wall time from a frame written to its HIGHRES_IMU received (p50, p99), matched by
  ``time_usec`` (the frame's sampler time);
* CPU per sample: the daemon process's utime + stime (``/proc/PID/stat``) over the measured
  window, divided by the samples received (after warm-up);
* reference: a bare pymavlink forwarder written here (receive one HIGHRES_IMU with
  ``recv_msg``, re-send it), driven with HIGHRES_IMU at the same rate: the floor of one
  wake-up per message on this machine.
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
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


def bench_daemon(rate_hz: int, method: str = "ms-rate",
                 python: tuple[str, ...] = (sys.executable,)) -> dict[str, float]:
    """The daemon at ``rate_hz``; ``python`` is the interpreter command (add cProfile to profile it)."""
    port = _free_port()
    rx = _Arrivals(port)
    rx.start()
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    proc = subprocess.Popen(
        [*python, "-m", "gyrod", "--port", path, "--out", f"udpout:127.0.0.1:{port}", "--warmup-s",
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

        n_warm = int((WARMUP_S + 1.0) * rate_hz)
        _pace(rate_hz, WARMUP_S + 1.0, emit)
        cpu0 = _cpu_s(proc.pid)
        got0 = len(arrivals)
        written_before = len(written)
        _pace(rate_hz, MEASURE_S, lambda k, n: emit(k + n_warm, n))
        time.sleep(0.5)
        cpu1 = _cpu_s(proc.pid)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=30)
        os.close(master)
        os.close(slave)
        rx.close()
    measured = [t for t in list(written)[written_before:] if t in arrivals]
    if not measured:
        raise RuntimeError(f"no HIGHRES_IMU received from the daemon at {rate_hz} Hz: {stderr[-500:]}")
    lat = np.array([arrivals[t] - written[t] for t in measured]) * 1e6
    n = len(arrivals) - got0
    return {"rate_hz": float(rate_hz), "latency_p50_us": float(np.percentile(lat, 50)),
            "latency_p99_us": float(np.percentile(lat, 99)), "cpu_us_per_sample": (cpu1 - cpu0) * 1e6 / max(n, 1),
            "received": float(n), "sent": float(int(MEASURE_S * rate_hz))}


def bench_forwarder(rate_hz: int) -> dict[str, float]:
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415

    p_in, p_out = _free_port(), _free_port()
    rx = _Arrivals(p_out)
    rx.start()
    proc = subprocess.Popen([sys.executable, "-c", FORWARDER, f"udpin:127.0.0.1:{p_in}", f"udpout:127.0.0.1:{p_out}"],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    proc.stdout.readline()
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    arrivals = rx.times

    def emit(k: int, n: int) -> None:
        for i in range(k, k + n):
            msg = enc.highres_imu_encode(1_000_000 + i, 0, 0, 0, 0.001, 0.002, 0.003, 0, 0, 0, 0, 0, 0, 25.0, 0x38)
            tx.sendto(msg.pack(enc), ("127.0.0.1", p_in))

    try:
        _pace(rate_hz, 1.0, emit)
        cpu0 = _cpu_s(proc.pid)
        got0 = len(arrivals)
        _pace(rate_hz, MEASURE_S, lambda k, n: emit(k + rate_hz, n))
        time.sleep(0.3)
        cpu1 = _cpu_s(proc.pid)
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
        tx.close()
        rx.close()
    n = len(arrivals) - got0
    return {"rate_hz": float(rate_hz), "cpu_us_per_message": (cpu1 - cpu0) * 1e6 / max(n, 1), "received": float(n)}


def bench_e2e(progress: bool = True) -> dict[str, Any]:
    """Both measurements at each rate; the ratio gyrod CPU per 3-axis sample / forwarder CPU
    per message (target <= 1.5) and latency p99 (target < 2 ms)."""
    out: dict[str, Any] = {}
    for rate in RATES_HZ:
        if progress:
            err(f"gyrod bench --e2e: {rate} Hz, daemon then bare pymavlink forwarder ({2 * (MEASURE_S + 4):.0f} s)")
        d = bench_daemon(rate)
        f = bench_forwarder(rate)
        out[f"{rate}hz"] = {**d, "forwarder_cpu_us_per_message": f["cpu_us_per_message"],
                            "cpu_ratio": d["cpu_us_per_sample"] / f["cpu_us_per_message"]}
    return out
