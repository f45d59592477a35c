"""``gyrod analyze LOG``: overlapping Allan deviation and the five IEEE Std 952 terms.

Prints, per axis, the ADEV curve (tau, ADEV, 1-sigma error, clusters), the fitted Q, N,
B, K, R in conventional units with the tau range the fit used (terms the range does not
constrain are marked so, with an upper bound) and the classic slope readings.
``--json`` prints one JSON object instead (axes under ``"axes"`` with ``--axis all``);
``--plot FILE.png`` writes a log-log plot with error bars and each term's asymptote;
``--kalibr imu.yaml`` writes Kalibr's IMU noise file (:mod:`gyrod.analysis.kalibr`: noise
density from N, random walk from K or its upper bound, the accelerometer too where the log
has one).

Input is any log :func:`gyrod.replay.load_log` reads (CSV, tlog, ULog, DataFlash, ROS bags; the
``log selection`` options pick the stream, ``--axes`` its axes); NaN/inf rates are refused
for every analysed axis; an axis the log does not have (a one-gyro CSV ``t_s,gz_dps``, or a
column NaN throughout) is skipped with a note under ``--axis all`` and an error when asked for.

A log that moves (:mod:`gyrod.analysis.motion`) is not analysed whole: the spans that move
are named and the longest still stretch is analysed (refused when it is shorter than
``MIN_STILL_S``); ``--with-motion`` analyses the whole record anyway.  A fit whose rms
relative residual exceeds ``POOR_FIT`` is said to be no measurement.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from gyrod.analysis.allan import (
    TERM_SYMBOLS,
    AllanDeviation,
    NoiseFit,
    allan_deviation,
    fit_noise_terms,
)
from gyrod.analysis.kalibr import accel_values, gyro_values, kalibr_yaml
from gyrod.analysis.motion import MotionReport, find_motion
from gyrod.commands.logopts import LOG_TYPES_HELP, add_log_options, log_select
from gyrod.console import Progress, err, out
from gyrod.errors import InputError
from gyrod.replay import GyroLog, load_log
from gyrod.samples import AXES, DEG_PER_RAD

#: shortest still stretch analysed when the log moves, s
MIN_STILL_S = 10.0
#: rms relative AVAR residual above which the five-term fit is said to be no measurement
POOR_FIT = 0.3


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod analyze",
        description="Overlapping Allan deviation and the IEEE Std 952 noise terms of a gyro log; "
                    "optionally Kalibr's imu.yaml.",
    )
    p.add_argument("log", metavar="LOG", help="gyro log: " + LOG_TYPES_HELP)
    p.add_argument("--axis", choices=("x", "y", "z", "all"), default="all",
                   help="axis to analyse (default all)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="write a log-log ADEV plot")
    p.add_argument("--kalibr", metavar="FILE.yaml",
                   help="write Kalibr's IMU noise file (gyroscope_noise_density rad/s/sqrt(Hz) from N, "
                        "gyroscope_random_walk rad/s^2/sqrt(Hz) from K, accelerometer keys where the log "
                        "has an accelerometer, update_rate, rostopic)")
    p.add_argument("--rostopic", default=None,
                   help="rostopic written with --kalibr (default: the Imu topic read, for a ROS bag; else /imu0)")
    p.add_argument("--with-motion", action="store_true",
                   help="analyse the whole log even where it moves (default: the longest still stretch)")
    add_log_options(p)
    return p


def _axis_rate(log: GyroLog, axis: int, explicit: bool) -> np.ndarray | None:
    """deg/s rate of one axis; None for an axis with no data under --axis all."""
    # strict per analysed axis: a log whose x and y hold no sensor (NaN throughout) is
    # still analysable on z
    if AXES[axis] not in log.axes and not explicit:
        return None
    return log.axis_dps(axis)


def _accel_fits(log: GyroLog, axes: list[str]) -> dict[str, NoiseFit] | None:
    """Five-term fits of the accelerometer axes (m/s^2 units), or None without one."""
    acc = log.accel
    if acc is None:
        return None
    fits: dict[str, NoiseFit] = {}
    for name in axes:
        try:
            fits[name] = fit_noise_terms(allan_deviation(acc.accel_m_s2[:, AXES.index(name)], acc.rate_hz))
        except ValueError as e:
            raise InputError(log.source, f"accelerometer axis {name}: {e}") from None
    return fits


def _write_kalibr(path: str, log: GyroLog, results: dict[str, tuple[AllanDeviation, NoiseFit]],
                  rostopic: str) -> dict[str, Any]:
    """Write the Kalibr file; returns its figures (key -> value, and which are bounds)."""
    gyro = {a: fit for a, (_, fit) in results.items()}
    accel = _accel_fits(log, list(results))
    text = kalibr_yaml(gyro, log.rate_hz, source=log.source, stream=log.stream, rostopic=rostopic,
                       accel=accel, accel_note=log.accel_note)
    try:
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as e:
        raise InputError(path, f"cannot write the Kalibr file: {e.strerror or e}") from None
    values = [*gyro_values(gyro), *(accel_values(accel) if accel else ())]
    doc: dict[str, Any] = {"path": path, "update_rate": log.rate_hz, "rostopic": rostopic}
    doc.update({v.key: v.value for v in values})
    doc["upper_bounds"] = [v.key for v in values if v.bound]
    return doc


def _still_slice(log: GyroLog, with_motion: bool) -> tuple[slice, MotionReport | None]:
    """The samples to analyse: the longest still stretch of a log that moves (said on stderr),
    else all; InputError when the still stretch is shorter than ``MIN_STILL_S``."""
    rate = log.samples.rate_rad_s[:, list(log.axis_indices)] * DEG_PER_RAD
    if not np.isfinite(rate).all():
        return slice(None), None  # refused per axis below, with the line
    motion = find_motion(rate, log.rate_hz)
    if not motion.moves:
        return slice(None), motion
    if with_motion:
        err(f"gyrod analyze: {log.source} {motion.describe()}: analysed whole (--with-motion); the terms "
            "then include the motion")
        return slice(None), motion
    a, b = motion.still
    if (b - a) / log.rate_hz < MIN_STILL_S:
        raise InputError(log.source, f"the log {motion.describe()} and its longest still stretch is "
                                     f"{(b - a) / log.rate_hz:.1f} s (at least {MIN_STILL_S:g} s needed): give a log "
                                     "recorded at rest, or --with-motion to analyse it whole anyway")
    t0, t1 = motion.still_s
    err(f"gyrod analyze: {log.source} {motion.describe()}: analysing its longest still stretch, "
        f"{t0:.1f}-{t1:.1f} s ({t1 - t0:.1f} of {motion.duration_s:.1f} s; --with-motion analyses it whole)")
    return slice(a, b), motion


def _jnum(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def axis_report(ad: AllanDeviation, fit: NoiseFit) -> dict[str, Any]:
    """The JSON-ready result of one axis."""
    terms: dict[str, Any] = {}
    for t in fit.terms:
        terms[t.symbol] = {
            "name": t.name,
            "slope": t.slope,
            "constrained": t.constrained,
            "value": _jnum(t.value) if t.constrained else None,
            "unit": t.unit,
            "conventional": _jnum(t.conventional) if t.constrained else None,
            "conventional_unit": t.conventional_unit,
            "fitted_value": _jnum(t.value),
            "upper_bound": _jnum(t.upper_bound),
            "share": _jnum(t.share),
            "note": t.note,
        }
        if t.symbol == "Q":
            terms["Q"]["arcsec"] = _jnum(t.arcsec) if t.constrained else None
    s = fit.slopes
    return {
        "n_samples": ad.n_samples,
        "rate_hz": ad.rate_hz,
        "duration_s": ad.duration_s,
        "adev": {
            "tau_s": ad.tau_s.tolist(),
            "adev_dps": ad.adev_dps.tolist(),
            "adev_err_dps": ad.adev_err_dps.tolist(),
            "n": ad.n.tolist(),
            "clusters": ad.clusters.tolist(),
        },
        "fit": {
            "tau_min_s": fit.tau_min_s,
            "tau_max_s": fit.tau_max_s,
            "n_taus": fit.n_taus,
            "rms_rel_residual": fit.rms_rel_residual,
            "terms": terms,
        },
        "slope_readings": {
            "N_dps_rt_hz": _jnum(s.n_dps_rt_hz),
            "N_deg_rt_h": _jnum(s.n_deg_rt_h),
            "N_segment_slope": s.n_slope,
            "B_dps": _jnum(s.b_dps),
            "B_deg_h": _jnum(s.b_deg_h),
            "B_tau_min_s": s.tau_min_s,
            "K_dps_rt_s": _jnum(s.k_dps_rt_s),
            "K_deg_h15": _jnum(s.k_deg_h15),
            "K_segment_slope": s.k_slope,
        },
    }


def _print_axis(name: str, ad: AllanDeviation, fit: NoiseFit) -> None:
    out(f"axis {name}: {ad.n_samples} samples at {ad.rate_hz:g} Hz ({ad.duration_s:g} s)")
    out(f"  {'tau [s]':>10} {'ADEV [deg/s]':>13} {'+-1 sigma':>10} {'clusters':>9}")
    for tau, a, e, k in zip(ad.tau_s, ad.adev_dps, ad.adev_err_dps, ad.clusters, strict=True):
        mark = "" if fit.tau_min_s <= tau <= fit.tau_max_s else "  (not fitted)"
        out(f"  {tau:10.4g} {a:13.5g} {e:10.2g} {k:9d}{mark}")
    out(f"  IEEE 952 five-term fit over tau {fit.tau_min_s:g}-{fit.tau_max_s:g} s "
        f"({fit.n_taus} taus, rms relative AVAR residual {100 * fit.rms_rel_residual:.1f} %):")
    for t in fit.terms:
        out(f"    {t.name:<20} {t.describe()}")
    s = fit.slopes
    k = (f"K = {s.k_deg_h15:.4g} deg/h^1.5 (+1/2 line at tau = 3 s, segment slope "
         f"{s.k_slope:+.2f})" if math.isfinite(s.k_dps_rt_s)
         else f"K: no +1/2 segment on the curve (steepest rise {s.k_slope:+.2f})")
    out("  slope readings: "
        f"N = {s.n_deg_rt_h:.4g} deg/sqrt(h) (-1/2 line at tau = 1 s, segment slope "
        f"{s.n_slope:+.2f}); B = {s.b_deg_h:.4g} deg/h (ADEV min / 0.664 at tau = "
        f"{s.tau_min_s:g} s); {k}")


def _plot(path: str, source: str, results: dict[str, tuple[AllanDeviation, NoiseFit]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.5 * len(results), 5.2), squeeze=False)
    styles = dict(zip(TERM_SYMBOLS, ("tab:purple", "tab:blue", "tab:green", "tab:orange",
                                     "tab:red"), strict=True))
    for ax, (name, (ad, fit)) in zip(axes[0], results.items(), strict=True):
        ax.errorbar(ad.tau_s, ad.adev_dps, yerr=ad.adev_err_dps, fmt="o", ms=3, color="k",
                    capsize=2, label="overlapping ADEV")
        tau = np.geomspace(ad.tau_s[0], ad.tau_s[-1], 200)
        ax.loglog(tau, fit.model_adev(tau), color="0.4", lw=1.5, label="five-term fit")
        for t in fit.terms:
            if t.value == 0.0:
                continue
            y = fit.term_adev(t.symbol, tau)
            label = (f"{t.symbol} = {t.conventional:.3g} {t.conventional_unit}"
                     if t.constrained else f"{t.symbol} (not constrained)")
            ax.loglog(tau, y, ls="--" if t.constrained else ":", color=styles[t.symbol],
                      label=label)
        ax.axvspan(fit.tau_min_s, fit.tau_max_s, color="0.9", zorder=0, label="fitted range")
        lo = float(np.min(ad.adev_dps - ad.adev_err_dps))
        ax.set_ylim(max(lo, float(np.min(ad.adev_dps)) / 3) * 0.7, float(np.max(ad.adev_dps)) * 2)
        ax.set_xlabel("tau [s]")
        ax.set_ylabel("Allan deviation [deg/s]")
        ax.set_title(f"{source}: axis {name}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as e:
        raise InputError(path, f"cannot write the plot: {e.strerror or e}") from None
    finally:
        plt.close(fig)


def run(args: argparse.Namespace) -> int:
    with Progress("analyze", 1.0, enabled=not args.json) as prog:
        log = load_log(args.log, log_select(args), with_accel=bool(args.kalibr))
        part, motion = _still_slice(log, args.with_motion)
        prog.update(0.3)
        wanted = list(range(3)) if args.axis == "all" else [AXES.index(args.axis)]
        results: dict[str, tuple[AllanDeviation, NoiseFit]] = {}
        skipped: list[str] = []
        for i, axis in enumerate(wanted):
            y = _axis_rate(log, axis, explicit=args.axis != "all")
            if y is None:
                skipped.append(AXES[axis])
                continue
            try:
                ad = allan_deviation(y[part], log.rate_hz)
                fit = fit_noise_terms(ad)
            except ValueError as e:
                raise InputError(log.source, f"axis {AXES[axis]}: {e}") from None
            results[AXES[axis]] = (ad, fit)
            prog.update(0.3 + 0.7 * (i + 1) / len(wanted))
    if not results:
        raise InputError(log.source, "no axis holds any finite rate")
    if skipped:
        err(f"gyrod analyze: {log.source} has gyro axes {', '.join(log.axes)} only: {', '.join(skipped)} skipped")
    for note in log.notes:
        err(f"gyrod analyze: {log.source}: {note}")
    for name, (_, fit) in results.items():
        if fit.rms_rel_residual > POOR_FIT:
            err(f"gyrod analyze: axis {name}: the five-term model fits the curve poorly (rms relative residual "
                f"{100 * fit.rms_rel_residual:.1f} %): its figures are no measurement of this gyro")
    if args.plot:
        _plot(args.plot, log.source, results)
    rostopic = args.rostopic or log.topic or "/imu0"
    kalibr = _write_kalibr(args.kalibr, log, results, rostopic) if args.kalibr else None
    if args.json:
        reports = {name: axis_report(ad, fit) for name, (ad, fit) in results.items()}
        doc: dict[str, Any] = {"source": log.source, "log_type": log.kind.value, "stream": log.stream,
                               "rate_hz": log.rate_hz, "notes": list(log.notes),
                               "motion": None if motion is None else {
                                   "moving_s": [list(span) for span in motion.moving_s],
                                   "analysed_s": (list(motion.still_s) if motion.moves and not args.with_motion
                                                  else [0.0, motion.duration_s])}}
        if kalibr is not None:
            doc["kalibr"] = kalibr
        if args.axis == "all":
            doc["axes"] = reports
            doc["skipped_axes"] = skipped
        else:
            doc["axis"] = args.axis
            doc.update(reports[args.axis])
        out(json.dumps(doc, allow_nan=False))
        return 0
    out(f"{log.source}: {log.kind.value}, {log.stream}, {len(log.samples)} samples at {log.rate_hz:g} Hz")
    for name, (ad, fit) in results.items():
        _print_axis(name, ad, fit)
    if args.plot:
        out(f"plot written to {args.plot}")
    if kalibr is not None:
        out(f"Kalibr imu.yaml written to {args.kalibr}: gyroscope_noise_density "
            f"{kalibr['gyroscope_noise_density']:.4g} rad/s/sqrt(Hz), gyroscope_random_walk "
            f"{kalibr['gyroscope_random_walk']:.4g} rad/s^2/sqrt(Hz)"
            + ("" if "accelerometer_noise_density" in kalibr else f" (no accelerometer keys: {log.accel_note})"))
    return 0
