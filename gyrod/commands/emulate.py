"""``gyrod emulate``: play a log as the sampler board (pty) or as a flight controller (MAVLink)."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Iterator
from types import FrameType

from gyrod.commands.logopts import LOG_TYPES_HELP, add_log_options, log_select
from gyrod.console import err, out
from gyrod.drivers.adxrs300 import WireFormat
from gyrod.errors import InputError
from gyrod.lab.emulate import MavlinkFlightController, PtyBoard, play
from gyrod.replay import open_log, paced
from gyrod.samples import SampleBlock


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod emulate",
        description=(
            "Hardware in the loop without hardware. --pty creates a pseudo-terminal, prints its path on "
            "the first line of stdout and streams LOG on it in the sampler board's serial format at "
            "recorded pace; point gyrod --port at it. The board carries the gyros of the log's axes "
            "(--axes x: a one-gyro board; the others are marked not fitted). --mavlink URL plays LOG as a "
            "flight controller sending RAW_IMU (mrad/s) and HEARTBEAT; point gyrod --mavlink udpin:... at it "
            "(an axis the log lacks is sent as 0: give the daemon the same --axes)."
        ),
        epilog="example: gyrod emulate log.csv --pty --link /tmp/gyro0 &  gyrod --port /tmp/gyro0",
    )
    p.add_argument("log", help="log to play: " + LOG_TYPES_HELP)
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--pty", action="store_true", help="emulate the sampler board on a new pseudo-terminal")
    mode.add_argument("--mavlink", metavar="URL", help="emulate a flight controller, e.g. udpout:127.0.0.1:14560")
    p.add_argument("--link", metavar="PATH", help="keep a stable symlink PATH -> the pty (with --pty)")
    p.add_argument("--format", choices=["binary", "ascii"], default="binary", help="serial format (default binary)")
    p.add_argument("--speed", default="1", help="1 = recorded pace (default), 10 = ten times faster, max")
    p.add_argument("--loop", action="store_true", help="play the log again and again")
    p.add_argument("--count", type=int, metavar="N", help="stop after N samples")
    p.add_argument("--wait-reader", action="store_true",
                   help="with --pty: play only once a program has opened the port, so that it gets the log "
                        "from its first sample (a real board streams from power-on, and what it sends before "
                        "the port is opened is lost; that is the default)")
    p.add_argument("--imus", metavar="all|LIST",
                   help="with --mavlink and a tlog: send every IMU instance of the log (or those listed, e.g. "
                        "0,1,2) as an ArduPilot autopilot does: 0 as RAW_IMU, 1 and 2 as SCALED_IMU2 / SCALED_IMU3")
    add_log_options(p)
    return p


def _stop(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(0)


def run(args: argparse.Namespace) -> int:
    try:
        speed = None if args.speed == "max" else float(args.speed)
    except ValueError:
        raise InputError("--speed", f"not a number or max: {args.speed!r}") from None
    if speed is not None and speed <= 0:
        raise InputError("--speed", "must be positive")
    if args.imus is not None:
        return _run_imus(args, speed)
    select = log_select(args)
    first = open_log(args.log, select=select)  # opens (and checks) the log before any device is made
    if args.wait_reader and not args.pty:
        raise InputError("--wait-reader", "applies to --pty only (a MAVLink peer is not opened)")
    target: PtyBoard | MavlinkFlightController
    if args.pty:
        target = PtyBoard(WireFormat(args.format), link=args.link, axes=tuple(first.axes))
        out(args.link or target.path)
    else:
        target = MavlinkFlightController(args.mavlink)
        out(args.mavlink)
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, _stop)
    started = [False]

    def blocks() -> Iterator[SampleBlock]:
        if not started[0]:
            started[0] = True
            return first
        return open_log(args.log, select=select)

    try:
        if isinstance(target, PtyBoard) and args.wait_reader:
            err(f"gyrod emulate: waiting for a program to open {args.link or target.path}")
            target.wait_for_reader()
        sent = play(paced(blocks, speed, loop=args.loop), target, args.count)
    except KeyboardInterrupt:
        sent = target.counters.samples
    finally:
        target.close()
    c = target.counters
    err(f"gyrod emulate: {sent} samples sent; {c.bytes_written} bytes written, {c.bytes_dropped} dropped")
    return 0


def _run_imus(args: argparse.Namespace, speed: float | None) -> int:
    """``--imus``: a tlog's IMU instances as a flight controller streams them."""
    import time  # noqa: PLC0415

    from gyrod.config import parse_imus  # noqa: PLC0415
    from gyrod.replay import LogKind, sniff  # noqa: PLC0415
    from gyrod.replay.tlog import TlogMultiReader, imu_instances, scan_tlog  # noqa: PLC0415

    if not args.mavlink:
        raise InputError("--imus", "needs --mavlink (several IMUs are sent as MAVLink messages)")
    try:
        want = parse_imus(args.imus)
    except ValueError as e:
        raise InputError("--imus", str(e)) from None
    if sniff(args.log) is not LogKind.TLOG:
        raise InputError(args.log, "--imus plays the IMU instances of a MAVLink tlog")
    found = imu_instances(scan_tlog(args.log), args.log, want)
    instances = tuple(i for i, _ in found)
    target = MavlinkFlightController(args.mavlink)
    out(args.mavlink)
    sys.stdout.flush()
    signal.signal(signal.SIGTERM, _stop)
    wall0, t0 = time.monotonic(), None
    try:
        for blocks in TlogMultiReader(args.log, [s for _, s in found], block_size=16):
            tmax = max((int(b.t_us.max()) for b in blocks if len(b)), default=None)
            if speed is not None and tmax is not None:
                t0 = tmax if t0 is None else t0
                wait = wall0 + (tmax - t0) * 1e-6 / speed - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            target.write_instances(blocks, instances)
    except KeyboardInterrupt:
        pass
    finally:
        target.close()
    err(f"gyrod emulate: {target.counters.samples} samples of IMU instances {', '.join(map(str, instances))} sent")
    return 0
