"""``gyrod compare``: the paper's Tables 1, 3, 4 on a log, with each method's gain and lag."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from gyrod.commands.logopts import LOG_TYPES_HELP, add_log_options, log_select
from gyrod.console import Progress, err, out
from gyrod.errors import InputError
from gyrod.estimators.kalman import AlphaMode
from gyrod.lab.compare import COMPARED, PAPER_TABLE1, PAPER_TABLE3, Comparison, compare
from gyrod.replay import load_log
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import AXES

DEFAULT_SIM = {"duration_s": 2400.0, "rate_hz": 10.0, "seed": 1}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod compare",
        description=(
            "Reproduce the paper's Table 1 (variance of each wavelet scale), Table 3 (output "
            "variance per method) and Table 4 (Allan terms) on a static log, and report what "
            "the paper did not: each method's DC gain and lag on a known rate overlay. A gain "
            "below 1 means the method shrinks real rotations; the paper's variance figures "
            "largely come from that shrinkage."
        ),
        epilog="Without LOG, a 40 min, 10 Hz ADXRS300-like log is simulated (seed 1), like the paper's.",
    )
    p.add_argument("log", nargs="?", help="static gyro log: " + LOG_TYPES_HELP + "; default: simulated")
    p.add_argument("--axis", choices=[*AXES, "all"], default=None,
                   help="gyro axis, all = every axis the log has (default x, or the log's first axis when it "
                        "has no x gyro)")
    p.add_argument("--decimate", type=int, default=1, metavar="N",
                   help="average blocks of N samples first (e.g. 10 turns 100 Hz into the paper's 10 Hz)")
    p.add_argument("--alpha-mode", choices=["nominal", "cumulative"], default="nominal",
                   help="ms-fakf's reading of alpha: R_k = alpha_k R0 (nominal, default) or alpha_k R_k-1")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    add_log_options(p)
    return p


def _cached_default_ok(path: Path, n_expected: int) -> str:
    """"" when the cached default log at ``path`` holds the ``n_expected`` samples it was
    written with, else why not (absent, unreadable, cut short, other content)."""
    if not path.is_file():
        return "absent"
    from gyrod.replay.csvlog import load_csv_log  # noqa: PLC0415

    try:
        n = len(load_csv_log(path).samples)
    except InputError as e:
        return f"unreadable ({e.problem})"
    return "" if n == n_expected else f"{n} samples instead of {n_expected}"


def _default_log() -> Path:
    """The simulated default log, cached in the temp folder; a cached file that does not hold
    exactly the expected samples (cut short by a killed run, say) is written again."""
    from gyrod.lab.simulate import simulate_adxrs300  # noqa: PLC0415

    path = Path(tempfile.gettempdir()) / "gyrod-default-adxrs300-10hz-40min.csv"
    n_expected = int(round(DEFAULT_SIM["duration_s"] * DEFAULT_SIM["rate_hz"]))
    why = _cached_default_ok(path, n_expected)
    if why:
        if why != "absent":
            err(f"gyrod compare: the cached default log {path} is {why}: writing it again")
        samples = simulate_adxrs300(DEFAULT_SIM["duration_s"], DEFAULT_SIM["rate_hz"], int(DEFAULT_SIM["seed"]))
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".csv", dir=path.parent)
        os.close(fd)
        try:
            write_csv_log(tmp, samples)
            os.replace(tmp, path)  # whole or not at all, for a concurrent or killed run
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path


def _table(c: Comparison) -> list[str]:
    lines = [f"== {c.source}  axis {c.axis}  {c.samples} samples at {c.rate_hz:g} Hz "
             f"({c.samples / c.rate_hz / 60:.1f} min)", "",
             "Table 1: variance of the raw signal and of each reconstructed scale, (deg/s)^2",
             f"  {'':8s}{'gyrod':>10s}{'paper':>10s}"]
    for name, v in c.band_variance_dps2.items():
        lines.append(f"  {name:8s}{v:10.4f}{PAPER_TABLE1[name]:10.4f}")
    lines.append(f"  A4+D4+D3+D2+D1 reconstructs the signal to {c.model.sum_error * 57.29577951308232:.1e} deg/s")
    lines += ["", "AR(2) per scale (x(k+1) = a1 x(k) + a2 x(k-1) + e), residual variance q and "
              "Ljung-Box p (p < 0.05: residual not white)",
              f"  {'band':6s}{'a1':>9s}{'a2':>9s}{'q (deg/s)^2':>14s}{'LB p':>8s}"]
    for b in c.model.bands:
        lines.append(f"  {b.name:6s}{b.a1:9.4f}{b.a2:9.4f}{b.q * 57.29577951308232**2:14.5f}"
                     f"{b.ljung_box_p:8.3f}{'  (stabilised)' if b.stabilised else ''}")
    lines += ["", "Table 3 + what the paper left out: output variance, DC gain, lag, Allan N and B",
              f"  {'method':15s}{'var (deg/s)^2':>14s}{'paper':>8s}{'DC gain':>9s}{'lag s':>8s}"
              f"{'N deg/rt(h)':>12s}{'B deg/h':>9s}"]
    for name, r in c.methods.items():
        paper = f"{PAPER_TABLE3[name]:8.4f}" if name in PAPER_TABLE3 else f"{'-':>8s}"
        n_term, b_term = r.allan.term("N"), r.allan.term("B")
        b_txt = f"{b_term.conventional:9.2f}" if b_term.constrained else f"{'n/c':>9s}"
        lines.append(f"  {name:15s}{r.variance_dps2:14.4f}{paper}{r.dc_gain:9.3f}{r.lag_s:8.3f}"
                     f"{n_term.conventional:12.3f}{b_txt}{'' if r.causal else '  offline, non-causal'}")
    lines += ["", "Table 4: the five IEEE Std 952 Allan terms of each output",
              f"  {'method':15s}" + "".join(f"{t.symbol + ' ' + t.conventional_unit:>18s}"
                                           for t in c.methods['raw'].allan.terms)]
    for name, r in c.methods.items():
        cells = "".join(f"{t.conventional:18.4g}" if t.constrained else f"{'n/c':>18s}" for t in r.allan.terms)
        lines.append(f"  {name:15s}{cells}")
    lines += ["  (n/c: the record's tau range does not constrain that term)", "",
              "Read this: a DC gain of g means a real rotation comes out multiplied by g. The paper's "
              "variance reductions are mostly that shrinkage; gyrod's default (ms-rate) keeps gain 1."]
    return lines


def run(args: argparse.Namespace) -> int:
    if args.decimate < 1:
        raise InputError("--decimate", "must be a positive integer")
    path = Path(args.log) if args.log else _default_log()
    if not args.log and not args.json:
        err(f"gyrod compare: no LOG given; using a simulated ADXRS300 log {path}")
    log = load_log(path, log_select(args))
    if not args.json:
        for note in log.notes:
            err(f"gyrod compare: {log.source}: {note}")
    if args.axis == "all":
        axes = list(log.axes)
    elif args.axis is None:
        axes = ["x" if "x" in log.axes else log.axes[0]]
    else:
        axes = [args.axis]  # an axis the log lacks: InputError from axis_rad_s
    results = []
    rate_hz = log.rate_hz / args.decimate
    with Progress("compare", len(axes) * len(COMPARED), enabled=not args.json) as bar:
        for i, axis in enumerate(axes):
            z = log.axis_rad_s(AXES.index(axis))
            if args.decimate > 1:
                n = z.shape[0] // args.decimate
                z = z[: n * args.decimate].reshape(n, args.decimate).mean(axis=1)
            def step(k: float, i: int = i) -> None:
                bar.update(i * len(COMPARED) + k)

            try:
                results.append(compare(z, rate_hz, source=str(path), axis=axis,
                                       alpha_mode=AlphaMode[args.alpha_mode.upper()], progress=step))
            except ValueError as e:
                raise InputError(log.source, f"{log.stream} axis {axis}: cannot compare: {e}") from None
    if args.json:
        objs = [r.to_dict() for r in results]
        out(json.dumps(objs[0] if len(objs) == 1 else {"log": str(path), "axes": {o["axis"]: o for o in objs}},
                       default=lambda v: v.item() if isinstance(v, np.generic) else str(v)))
    else:
        for r in results:
            out("\n".join(_table(r)))
            out()
    return 0
