"""``gyrod evaluate``: score every method on truth overlays of real static gyro noise.

Results (one text table, or one JSON object with ``--json``) go to stdout; progress goes
to stderr.  See :mod:`gyrod.lab.evaluate` for the scenarios and metrics.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gyrod.console import Progress, err, out
from gyrod.errors import InputError
from gyrod.lab import evaluate as ev
from gyrod.samples import AXES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod evaluate",
        description="Score every method on real static gyro noise plus synthetic true rates.",
    )
    p.add_argument("--noise", metavar="LOG", nargs="+", default=None,
                   help="static noise log(s), any type gyrod reads (bias included); several logs are scored "
                        "one after the other (e.g. runs not used for tuning); default: the ADIS16405 run 1 "
                        "in ../shared/data (or $GYROD_SHARED_DATA)")
    p.add_argument("--axis", choices=[*AXES, "all"], default="x", help="noise axis (default x)")
    p.add_argument("--part", choices=["tune", "heldout", "all"], default="heldout",
                   help="which half of the noise record (ms-rate was tuned on the first half of "
                        "the x axis; default heldout: the second half)")
    p.add_argument("--scenario", action="append", choices=list(ev.SCENARIOS + ev.FIELD_SCENARIOS), default=None,
                   help="only these scenarios (repeatable; default all)")
    p.add_argument("--scored-s", type=float, default=ev.SCORED_S,
                   help=f"scored seconds per trial after the {ev.STILL_S:g} s still start "
                        f"(default {ev.SCORED_S:g})")
    p.add_argument("--no-paper", action="store_true", help="skip the paper's methods")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--field", action="store_true",
                   help="the scenarios outside the lab protocol: knocks, vibration lines 5-45 Hz, vibration "
                        "from power-on, broadband vibration, and through the whole pipeline: motion inside the "
                        "warm-up, a 25 s still start, an outage and a restart (saved state) in motion, always "
                        "airborne (hover wobble from power-on), host arrival timestamps, 2 Hz telemetry")
    p.add_argument("--plot", metavar="DIR", default=None, help="write one PNG per scenario")
    return p


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def _plot(results: list[ev.Result], summary: dict[str, Any], scenarios: list[str],
          folder: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    base = [m for m in summary if m.startswith(("bias", "pt1", "bw2"))]
    for sc in scenarios:
        rs = [r for r in results if r.trial.scenario == sc and r.trial.axis == results[0].trial.axis]
        if not rs:
            continue
        best = min(base, key=lambda m: summary[m][sc]["rms"]) if base else None
        tr = rs[0].trial
        t = np.arange(tr.truth_dps.size) / tr.rate_hz
        zoom = _zoom_window(sc, tr.truth_dps, tr.rate_hz)
        fig, axs = plt.subplots(2 if zoom else 1, 1, figsize=(11, 7.5 if zoom else 4.5), squeeze=False)
        raw = next((r for r in rs if r.method == "raw"), None)
        for ax, (i0, i1) in zip(axs[:, 0], [(0, t.size), *([zoom] if zoom else [])], strict=True):
            sl = slice(i0, i1)
            if raw is not None:
                ax.plot(t[sl], raw.out_dps[sl], lw=0.3, color="0.7", label="raw")
            for r in rs:
                if r.method == best:
                    ax.plot(t[sl], r.out_dps[sl], lw=0.6, label=f"best baseline ({best})")
                if r.method == "ms-rate":
                    ax.plot(t[sl], r.out_dps[sl], lw=0.6, label="gyrod ms-rate")
            ax.plot(t[sl], tr.truth_dps[sl], lw=1.0, color="k", label="truth")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("rate (deg/s)")
            ax.legend(loc="upper right", fontsize=8)
        axs[0, 0].set_title(f"{sc}, axis {tr.axis}" + (" (below: a close-up)" if zoom else ""))
        path = folder / f"evaluate_{sc}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(str(path))
    return written


def _zoom_window(scenario: str, truth_dps: np.ndarray, rate_hz: float) -> tuple[int, int] | None:
    """A close-up where a full-length plot shows nothing: 6 s around the first knock, 1 s of a
    vibration 200 s into the scored part."""
    if scenario == "knock":
        k = int(np.flatnonzero(truth_dps)[0])
        return max(0, k - int(rate_hz)), k + int(5 * rate_hz)
    if scenario.startswith("vib"):
        k = int((ev.STILL_S + 200.0) * rate_hz)
        return k, min(truth_dps.size, k + int(rate_hz))
    return None


def run(args: argparse.Namespace) -> int:
    logs = args.noise or [None]
    if args.json:
        outs = [_run_one(args, log) for log in logs]
        out(json.dumps(_clean(outs[0] if len(outs) == 1 else outs)))
        return 0
    for i, log in enumerate(logs):
        if i:
            out("")
        _run_one(args, log)
    return 0


def _run_one(args: argparse.Namespace, log: str | None) -> dict[str, Any]:
    """Score one noise log; prints the tables (unless --json) and returns the JSON record."""
    from gyrod.lab import field_eval as fe

    noise, rate_hz, source = ev.load_noise(log)
    noise = ev.split_noise(noise, args.part)
    present = [ax for a, ax in enumerate(AXES) if bool(np.isfinite(noise[:, a]).all())]  # absent axes are NaN
    if args.axis != "all" and args.axis not in present:
        raise InputError(source, f"has no {args.axis} axis (it has {', '.join(present)}): pass --axis "
                         f"{present[0] if present else 'x'} or --axis all")
    axes = present if args.axis == "all" else [args.axis]
    scenarios = args.scenario or list(ev.FIELD_SCENARIOS if args.field else ev.SCENARIOS)
    if args.scored_s <= 0:
        raise InputError("--scored-s", "must be positive")
    trials = ev.make_trials(noise, rate_hz, axes, scenarios, scored_s=args.scored_s)
    methods, notes = ev.all_methods(include_paper=not args.no_paper)
    for note in notes:
        err(f"gyrod evaluate: {note}")
    total = len(trials) * len(methods)
    with Progress("evaluate", total, enabled=not args.json) as bar:
        results = ev.evaluate(trials, methods, progress=bar.update)
    summary = ev.summarize(results)
    floor = ev.slow_turn_floor(noise, rate_hz, axes)
    plots = _plot(results, summary, scenarios, Path(args.plot)) if args.plot else []
    field: dict[str, Any] = {}
    if args.field and not args.scenario:
        pipeline_scenarios = [*fe.PIPELINE_SCENARIOS, *fe.STREAM_SCENARIOS]
        with Progress("pipeline scenarios", len(pipeline_scenarios) * len(fe.PIPELINE_METHODS),
                      enabled=not args.json) as bar:
            field = fe.evaluate_field(noise, rate_hz, pipeline_scenarios, progress=bar.update)
    record = {"noise": source, "part": args.part, "axes": axes, "rate_hz": rate_hz, "scored_s": args.scored_s,
              "summary": summary, "slow_turn": floor, "pipeline": field, "plots": plots, "notes": notes}
    if args.json:
        return record
    out(f"noise {source}, part {args.part}, axes {','.join(axes)}, {rate_hz:g} Hz, "
        f"{args.scored_s:g} s scored per trial")
    for line in ev.format_table(summary, scenarios):
        out(line)
    out("")
    out("ms-rate slow-turn floor: gain (mean output / truth, from 60 s after onset) and "
        "first motion flag (s)")
    for rate, d in floor.items():
        g = ", ".join(f"{x:.3f}" for x in d["gain_after_settle"])
        f = ", ".join("never" if not math.isfinite(x) else f"{x:.1f}" for x in d["first_motion_s"])
        out(f"  {rate:>5} deg/s: gain {g}; flagged at {f}")
    if field:
        out("")
        for line in fe.format_field(field):
            out(line)
    for p in plots:
        out(f"plot: {p}")
    return record
