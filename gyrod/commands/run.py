"""``gyrod [options]``: the daemon.  Config -> validate -> endpoints -> loop."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import fields
from typing import Any

from gyrod.commands import COMMAND_HELP
from gyrod.config import DaemonConfig, build_config, load_toml
from gyrod.console import err, out
from gyrod.daemon import Daemon

FLAG_NAMES = {"port": "--port", "mavlink": "--mavlink", "replay": "--replay"}
#: the large third-party modules a run may or may not load (docs/sizing.md):
#: the summary's ``heavy_modules`` lists those this run loaded
HEAVY_MODULES = ("scipy", "scipy.linalg", "scipy.signal", "scipy.special", "scipy.optimize", "pandas", "matplotlib",
                 "pyarrow", "pywt", "numba", "llvmlite", "rerun", "allantools", "pyulog")


def heavy_modules_loaded() -> list[str]:
    """The names of ``HEAVY_MODULES`` this process has imported (sorted)."""
    return sorted(m for m in HEAVY_MODULES if m in sys.modules)


def peak_rss_mb() -> float | None:
    """This process's peak resident memory since it started (``VmHWM`` of /proc/self/status,
    MB), None where there is no /proc.  Not ``getrusage``'s ``ru_maxrss``: that also counts the
    memory of the process gyrod was forked from (a large test runner, say) before its exec."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        return None
    return None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Drift-compensated gyro rates from an ADXRS300 sampler board (--port), a MAVLink IMU "
            "(--mavlink) or a recorded log (--replay), republished as MAVLink HIGHRES_IMU in rad/s.\n\n"
            "Warm-up: the drift model is identified from the first still stretch of --warmup-s seconds "
            "(heartbeat BOOT; meanwhile every sample goes out unmodelled: measured minus the best bias known, "
            "flagged UNMODELLED); segments that move are never taken as noise (--sensor sets the noise bound). "
            "Motion after a still stretch of --warmup-min-s seconds identifies on that stretch. Then every "
            "sample is filtered (ACTIVE). With --state-file the model survives restarts: a matching saved "
            "state makes the daemon ACTIVE from its first sample.\n\n"
            "examples:\n"
            "  gyrod --port /dev/ttyUSB0                   sampler board, out to udpout:127.0.0.1:14550\n"
            "  gyrod --mavlink udpin:127.0.0.1:14551 --message SCALED_IMU --imu-instance 1\n"
            "  gyrod --replay log.csv --speed max --out csv:filtered.csv\n"
            "  gyrod --replay run.bag --speed max --out mcap:filtered.mcap   ROS bag in, MCAP for Foxglove out\n"
            "  gyrod --replay log.csv --rerun spawn       watch it live in the rerun viewer\n\n"
            "other commands (gyrod COMMAND --help):\n" + COMMAND_HELP
        ),
        epilog="Exit codes: 0 ok, 1 internal error, 2 bad input or configuration, 3 device error.",
    )
    p.add_argument("--config", metavar="FILE.toml", help="read settings from a TOML file (flags override it)")
    p.add_argument("--print-config", action="store_true", help="print the effective configuration as TOML and exit")
    p.add_argument("--summary-json", action="store_true", help="print the exit summary as JSON on stdout")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    groups: dict[str, argparse._ArgumentGroup] = {}
    for f in fields(DaemonConfig):
        sec = f.metadata["section"]
        g = groups.setdefault(sec, p.add_argument_group(sec))
        flag = FLAG_NAMES.get(f.name, "--" + f.name.replace("_", "-"))
        default = f.default if f.default is not None and not callable(f.default) else None
        shown = f" (default {default})" if default not in (None, "", False) and f.name != "out" else ""
        if f.name == "out":
            g.add_argument(flag, dest="out", action="append", metavar="URL",
                           help=f.metadata["help"] + " (default udpout:127.0.0.1:14550)")
        elif isinstance(f.default, bool):
            g.add_argument(flag, dest=f.name, action="store_const", const=True, default=None, help=f.metadata["help"])
        else:
            typ = type(f.default) if isinstance(f.default, int | float) else str
            g.add_argument(flag, dest=f.name, type=typ, default=None, metavar={int: "N", float: "X"}.get(typ, "VALUE"),
                           help=f.metadata["help"] + shown)
    return p


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="gyrod: %(levelname)s: %(message)s")
    file_values = load_toml(args.config) if args.config else {}
    flags = {f.name: getattr(args, f.name) for f in fields(DaemonConfig)}
    if flags["out"] is not None:
        flags["out"] = tuple(flags["out"])
    if args.print_config:
        merged = {**file_values, **{k: v for k, v in flags.items() if v is not None}}
        placeholder: tuple[str, ...] = ()
        if not any(merged.get(k) for k in ("port", "mavlink", "replay")):
            merged["replay"] = "LOG.csv"  # to validate the rest; printed as a comment: the file names no input
            placeholder = ("replay",)
        out(build_config(file_values, merged).to_toml(commented=placeholder))
        if placeholder:
            err("gyrod: no input given: set one of port, mavlink or replay in [input] before using this file")
        return 0
    cfg = build_config(file_values, flags)
    if cfg.imus is not None:
        return _run_fused(cfg, args)
    code, summary = _serve(Daemon(cfg))
    summary["heavy_modules"] = heavy_modules_loaded()
    summary["peak_rss_mb"] = peak_rss_mb()
    if args.summary_json:
        out(json.dumps(summary))
    else:
        p = summary["pipeline"]
        axes = summary["axes"] or "unknown (no sample came)"
        err(f"gyrod: gyro axes {axes}: {p['samples_in']} samples in, {p['samples_out']} out "
            f"({p['samples_out'] - p['unmodelled_out']} filtered, {p['unmodelled_out']} unmodelled), "
            f"{p['warmup_samples']} in warm-up; dropped: {p['not_finite']} not finite, "
            f"{p['out_of_order']} out of order, {p['duplicates']} duplicates; {p['saturated']} saturated; "
            f"{p['gaps']} gaps ({p['samples_missing']} samples missing); {p['refits']} refits "
            f"({p['refits_skipped_motion']} skipped while moving, {p['refits_skipped_busy']} while one ran); "
            f"{summary['reconnects']} reconnects; {summary['wall_s']:.1f} s")
        w = summary["warmup"]
        if summary["timing"] is not None:
            whose = " (the saved state's)" if w["source"] == "saved" else ""
            err(f"gyrod: timing{whose}: {summary['timing']['text']}")
        if w["reason"]:
            err(f"gyrod: {w['reason']}")
        elif w["source"] == "saved":
            err("gyrod: the model came from the saved state and was not re-verified by a still stretch in this run")
    return code


def _serve(daemon: Any) -> tuple[int, dict[str, Any]]:
    """config -> endpoints -> loop -> close, the same for both daemons: the exit code and the
    summary (read after the endpoints are closed, so it counts everything they did)."""
    try:
        daemon.open_endpoints()
        code = daemon.run()
    finally:
        daemon.close()
    return code, daemon.summary()


def _run_fused(cfg: DaemonConfig, args: argparse.Namespace) -> int:
    """The daemon with ``--imus`` (:mod:`gyrod.fusion_run`): several IMUs, one fused output."""
    from gyrod.fusion_run import FusionDaemon  # noqa: PLC0415

    code, summary = _serve(FusionDaemon(cfg))
    if args.summary_json:
        out(json.dumps(summary))
    else:
        f = summary["fusion"]
        err(f"gyrod: fused IMUs {summary['imus']} (axes {summary['axes']}): {summary['fused_out']} fused samples "
            f"out; votes out {f.get('votes_out', 0)} (stuck {f.get('out_stuck', 0)}, railed {f.get('out_railed', 0)}, "
            f"not finite {f.get('out_not_finite', 0)}, silent {f.get('out_silent', 0)}, disagree "
            f"{f.get('out_disagree', 0)}), back in {f.get('votes_in', 0)}; {summary['wall_s']:.1f} s")
    return code
