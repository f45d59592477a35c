"""The daemon's CPU on MAVLink input: RAW_IMU in over UDP, HIGHRES_IMU out, with the compiled
RAW_IMU parser (the default) against pymavlink's parsing chain in the same run.

``python -m gyrod.lab.mavlink_in_bench [--rates 250 1000] [--seconds 5] [--telemetry 0 3]`` prints, per
rate and number of other messages per sample (a flight controller's telemetry beside its IMU), the
daemon's CPU (utime + stime of the whole process, ``/proc``) per sample received over the
window, for both parsers, and their ratio.  The input is a paced stream of RAW_IMU frames
(ArduPilot's mrad/s) sent from this process to ``gyrod --mavlink udpin:127.0.0.1:P``; each
daemon gets the same stream.  ``--python-parser`` (internal) runs the daemon with
``MavlinkDriver(compiled=False)``, the pymavlink chain it had before.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
from typing import Any

import numpy as np

from gyrod.lab.e2e_bench import WARMUP_S, _Arrivals, _cpu_s, _free_port, _pace, machine
from gyrod.mavlink import dialect as mav


def _time_usec(k: int, rate_hz: int) -> int:
    """Sample k's time_usec."""
    return 1_000_000 + (k * 1_000_000) // rate_hz


def _frames(n: int, rate_hz: int, telemetry: int) -> list[list[bytes]]:
    """Per sample, a RAW_IMU frame (MAVLink 2) of a still gyro with noise, ``rate_hz`` apart in
    time_usec, then ``telemetry`` other messages (ATTITUDE, VFR_HUD, SCALED_PRESSURE in turn, as
    a flight controller streams them beside the IMU), each its own datagram."""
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


def bench(rate_hz: int, python_parser: bool, measure_s: float = 5.0, telemetry: int = 0) -> dict[str, float]:
    """One daemon run at ``rate_hz`` (``telemetry`` other messages per sample): CPU us per
    HIGHRES_IMU received over ``measure_s`` (utime + stime of the whole process), latency
    p50 / p99 (us) from a RAW_IMU sent to its HIGHRES_IMU received (matched by time_usec), the
    samples received and sent in the window: the keys of ``gyrod.lab.e2e_bench.bench_daemon``."""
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

        _pace(rate_hz, WARMUP_S + 1.0, emit)
        cpu0 = _cpu_s(proc.pid)
        written_before = len(written)
        _pace(rate_hz, measure_s, lambda k, n: emit(k + n_warm, n))
        time.sleep(0.5)
        cpu1 = _cpu_s(proc.pid)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=30)
        tx.close()
        rx.close()
    arrivals = rx.times
    measured = [t for t in list(written)[written_before:] if t in arrivals]
    if not measured:
        raise RuntimeError(f"no HIGHRES_IMU from the MAVLink daemon at {rate_hz} Hz: {stderr[-500:]}")
    lat = np.array([arrivals[t] - written[t] for t in measured]) * 1e6
    n = len(measured)  # the window's samples only, not the warm-up's still in flight
    return {"rate_hz": float(rate_hz), "latency_p50_us": float(np.percentile(lat, 50)),
            "latency_p99_us": float(np.percentile(lat, 99)), "cpu_us_per_sample": (cpu1 - cpu0) * 1e6 / n,
            "received": float(n), "sent": float(int(measure_s * rate_hz))}


def use_pymavlink_chain() -> None:
    """Make every MavlinkDriver built from now on in this process read with pymavlink's chain
    (``compiled=False``): the reference daemon of this bench."""
    from gyrod.drivers import mavlink_in  # noqa: PLC0415

    init = mavlink_in.MavlinkDriver.__init__

    def python_chain(self: Any, *args: Any, **kwargs: Any) -> None:
        kwargs["compiled"] = False
        init(self, *args, **kwargs)

    mavlink_in.MavlinkDriver.__init__ = python_chain


def _daemon(argv: list[str]) -> int:
    """The daemon with these arguments; with ``--python-parser`` first, on pymavlink's chain."""
    if argv and argv[0] == "--python-parser":
        argv = argv[1:]
        use_pymavlink_chain()
    from gyrod.cli import main  # noqa: PLC0415

    return int(main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] == "--daemon":
        return _daemon(args[1:])
    ap = argparse.ArgumentParser(prog="python -m gyrod.lab.mavlink_in_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", type=int, nargs="+", default=[250, 1000], help="RAW_IMU rates, Hz")
    ap.add_argument("--seconds", type=float, default=5.0, help="measured window per run, s")
    ap.add_argument("--telemetry", type=int, nargs="+", default=[0, 3],
                    help="other messages per RAW_IMU (a flight controller's stream beside the IMU)")
    ns = ap.parse_args(args)
    m = machine()
    sys.stdout.write(f"machine  {m['cpu_model']}, {m['logical_cores']} logical cores, Python {m['python']}\n")
    sys.stdout.write("   rate  others  compiled parser  pymavlink chain  ratio   (us of daemon CPU per sample)\n")
    for tel in ns.telemetry:
        for rate in ns.rates:
            hot = bench(rate, False, ns.seconds, tel)
            ref = bench(rate, True, ns.seconds, tel)
            h, r = hot["cpu_us_per_sample"], ref["cpu_us_per_sample"]
            sys.stdout.write(f"{rate:5d} Hz  {tel:6d}  {h:15.0f}  {r:15.0f}  {h / r:5.2f}\n")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
