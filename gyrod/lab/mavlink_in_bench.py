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
import sys
from typing import Any

from gyrod.lab.e2e_bench import bench_mavlink, machine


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
            hot = bench_mavlink(rate, ns.seconds, False, tel)
            ref = bench_mavlink(rate, ns.seconds, True, tel)
            h, r = hot["cpu_us_per_sample"], ref["cpu_us_per_sample"]
            sys.stdout.write(f"{rate:5d} Hz  {tel:6d}  {h:15.0f}  {r:15.0f}  {h / r:5.2f}\n")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
