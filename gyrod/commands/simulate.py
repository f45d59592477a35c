"""``gyrod simulate``: write an ADXRS300-like static log (see :mod:`gyrod.lab.simulate`).

Defaults (10 Hz, 2400 s) match the paper's recordings (10 Hz, 40 min).  The output is
the CSV format of :mod:`gyrod.replay.csvlog` (``t_us, gx_dps, gy_dps, gz_dps, temp_c``; with
``--axes`` only the gyro columns of those axes).
"""

from __future__ import annotations

import argparse
import math

from gyrod.console import err
from gyrod.errors import InputError
from gyrod.lab.simulate import DEFAULT_DURATION_S, DEFAULT_RATE_HZ, Adxrs300Params, simulate_adxrs300
from gyrod.replay.csvlog import MIN_SAMPLES, write_csv_log
from gyrod.samples import axes_name, parse_axes

#: ``--axes`` values of earlier versions: 3 (one sensor per axis) and 1 (z only)
LEGACY_AXES = {"3": "xyz", "1": "z"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod simulate",
        description="Write an ADXRS300-like static gyro log (CSV, deg/s) for compare/analyze.",
    )
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S",
                   help=f"record length in seconds (default {DEFAULT_DURATION_S:g}, "
                        "the paper's 40 min)")
    p.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                   help=f"sample rate in Hz (default {DEFAULT_RATE_HZ:g}, the paper's rate)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    p.add_argument("--axes", default="xyz", metavar="AXES",
                   help="the axes with an ADXRS300, e.g. z or xz (default xyz); only their columns are "
                        "written, each the same as in the three-axis log of that seed (3 and 1 are the "
                        "older spellings of xyz and z)")
    p.add_argument("--adc-bits", type=int, default=12, metavar="BITS",
                   help="ADC resolution on the 5 V reference, 0 for none (default 12: "
                        "LSB 0.244 deg/s)")
    p.add_argument("-o", "--output", required=True, metavar="FILE.csv",
                   help="output CSV (.gz compresses)")
    return p


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise InputError("--duration", f"must be a positive number of seconds, got {args.duration}")
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise InputError("--rate", f"must be a positive rate in Hz, got {args.rate}")
    if not 0 <= args.adc_bits <= 24:
        raise InputError("--adc-bits", f"must be 0 (no ADC) to 24, got {args.adc_bits}")
    n = int(round(args.duration * args.rate))
    if n < MIN_SAMPLES:
        raise InputError(
            "--duration", f"{n} samples is too short; logs need at least {MIN_SAMPLES}"
        )
    try:
        axes = parse_axes(LEGACY_AXES.get(args.axes, args.axes))
    except ValueError as e:
        raise InputError("--axes", str(e)) from None
    params = Adxrs300Params(adc_bits=args.adc_bits or None)
    block = simulate_adxrs300(args.duration, args.rate, args.seed, params, axes=axes)
    try:
        write_csv_log(args.output, block, axes=axes)
    except OSError as e:
        raise InputError(args.output, f"cannot write: {e.strerror or e}") from None
    err(f"gyrod simulate: wrote {len(block)} samples ({args.duration:g} s at {args.rate:g} Hz, "
        f"seed {args.seed}, axes {axes_name(axes)}) to {args.output}")
    return 0
