"""The warm-up guard on long still recordings: how often it calls a still sensor moving.

Every still stretch the guard would offer (:class:`gyrod.warmup.WarmupGuard`, ``warmup_s``
60 s, ``warmup_min_s`` 15 s, 64 samples) over the whole of each log, for each sensor
profile; a still recording should give no motion event at all (the 1 s segment tests and
the drift test of the last 8 segments alike).  With ``--nudge DPS`` the question is a yaw
turn of that rate that starts inside a default 60 s warm-up and goes on (``--axis``, z by
default, the other axes still; from ``--start-s``, 30 s by default): for every 600 s window
of the log, a fresh guard watches the first 61 s, and the windows in which it saw motion
before the warm-up completed are counted.  A turn it misses goes into the bias.  Run it as
``python -m gyrod.lab.guard_check LOG ...`` (default: the ADIS16405 runs 1-3 in
``../shared/data``); ``--json`` for one JSON object.  ``--skip-s S`` starts each log S
seconds in (the PX4 log's still minute: ``--skip-s 12``); ``--simulate HZ ...`` adds
simulated ADXRS300 logs (:mod:`gyrod.lab.simulate`, 3600 s, seed 0) at those rates.

With ``--hover RMS`` the question is hover wobble from power-on (the ``airborne`` field
scenario's motion, :func:`gyrod.lab.field_eval.hover_truth`, at RMS deg/s on every axis):
for every 600 s window of the log, a fresh guard watches the first 120 s of noise + wobble,
and the windows in which it offered a stretch (a model would be identified on motion) are
counted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from gyrod.console import out
from gyrod.lab.evaluate import shared_data_dir
from gyrod.replay import load_noise_dps
from gyrod.samples import RAD_PER_DEG
from gyrod.warmup import SENSOR_PROFILES, WarmupGuard, sensor_profile

DEFAULT_LOGS = ("adis16405/imu1_100hz.csv.gz", "adis16405/imu2_100hz.csv.gz", "adis16405/imu3_100hz.csv.gz")
WINDOW_S = 600.0


def still_run(rate_dps: np.ndarray, rate_hz: float, profile: str) -> dict[str, int]:
    """The guard over the whole (n, 3) recording: motion events (of them, the colour test's)
    and complete stretches."""
    g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
    n = rate_dps.shape[0]
    t_us = np.rint(np.arange(n) * 1e6 / rate_hz).astype(np.int64)
    z = rate_dps * RAD_PER_DEG
    stretches, pos, chunk = 0, 0, 100_000
    while pos < n:
        r = g.scan(t_us[pos : pos + chunk], z[pos : pos + chunk])
        if r is None:
            pos += min(chunk, n - pos)
        else:
            pos += r[0]
            stretches += 1
    return {"motion_events": g.motion_events, "colour_events": g.colour_events, "stretches": stretches}


def hover_windows(rate_dps: np.ndarray, rate_hz: float, profile: str, rms_dps: float,
                  watch_s: float = 120.0) -> dict[str, int]:
    """Windows of WINDOW_S: in how many a fresh guard (60 s warm-up, 15 s minimum) offered a
    stretch within ``watch_s`` of noise + hover wobble of ``rms_dps`` (seed = window index)."""
    from gyrod.lab.field_eval import hover_truth

    n = int(watch_s * rate_hz)
    t_us = np.rint(np.arange(n) * 1e6 / rate_hz).astype(np.int64)
    offered = total = 0
    for i, s0 in enumerate(range(0, rate_dps.shape[0] - int(WINDOW_S * rate_hz) + 1, int(WINDOW_S * rate_hz))):
        g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
        wobble = hover_truth(n, rate_hz, i, rms_dps)
        offered += int(g.scan(t_us, (rate_dps[s0 : s0 + n] + wobble) * RAD_PER_DEG) is not None)
        total += 1
    return {"windows": total, "offered": offered}


def nudged_windows(rate_dps: np.ndarray, rate_hz: float, profile: str, nudge_dps: float,
                   axis: int = 2, start_s: float = 30.0) -> dict[str, int]:
    """Windows of WINDOW_S: in how many a fresh guard (60 s warm-up) saw a turn of
    ``nudge_dps`` on ``axis`` from ``start_s`` on before its warm-up completed."""
    n = int(61.0 * rate_hz)
    t = np.arange(n) / rate_hz
    turn = np.zeros((n, 3))
    turn[:, axis] = np.where(t >= start_s, nudge_dps, 0.0)
    t_us = np.rint(np.arange(n) * 1e6 / rate_hz).astype(np.int64)
    seen = total = 0
    for s0 in range(0, rate_dps.shape[0] - int(WINDOW_S * rate_hz) + 1, int(WINDOW_S * rate_hz)):
        g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
        g.scan(t_us, (rate_dps[s0 : s0 + n] + turn) * RAD_PER_DEG)
        total += 1
        seen += int(g.motion_events > 0)
    return {"windows": total, "seen": seen}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gyrod.lab.guard_check", description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="*", help="still recordings, any log type gyrod reads (default: ADIS16405 runs 1-3)")
    p.add_argument("--nudge", type=float, metavar="DPS",
                   help="count the windows in which a turn of DPS deg/s, starting inside the warm-up, is seen")
    p.add_argument("--axis", choices=["x", "y", "z"], default="z", help="the turning axis (default z)")
    p.add_argument("--start-s", type=float, default=30.0, help="when the turn starts, s into the warm-up (default 30)")
    p.add_argument("--hover", type=float, metavar="RMS",
                   help="count the warm-ups in which hover wobble of RMS deg/s from power-on got a stretch offered")
    p.add_argument("--skip-s", type=float, default=0.0, help="start each log this many seconds in")
    p.add_argument("--simulate", type=float, nargs="*", default=[], metavar="HZ",
                   help="also simulated ADXRS300 logs (3600 s, seed 0) at these rates")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    logs: list[tuple[str, np.ndarray, float]] = []
    for path in [Path(x) for x in a.logs] or ([] if a.simulate else [shared_data_dir() / x for x in DEFAULT_LOGS]):
        rate_dps, rate_hz, _ = load_noise_dps(path)
        logs.append((path.name, rate_dps[int(round(a.skip_s * rate_hz)) :], rate_hz))
    for hz in a.simulate:
        from gyrod.lab.simulate import simulate_adxrs300

        blk = simulate_adxrs300(3600.0, hz, seed=0)
        logs.append((f"adxrs300-sim-{hz:g}Hz", blk.rate_rad_s / RAD_PER_DEG, hz))
    res: dict[str, Any] = {}
    for name, rate_dps, rate_hz in logs:
        for profile in SENSOR_PROFILES:
            key = f"{name} {profile}"
            if a.hover is not None:
                r = hover_windows(rate_dps, rate_hz, profile, a.hover)
                res[key] = r
                line = f"hover {a.hover:g} deg/s RMS: a stretch offered in {r['offered']} of {r['windows']} warm-ups"
            elif a.nudge is None:
                r = still_run(rate_dps, rate_hz, profile)
                res[key] = r
                line = (f"{r['motion_events']} motion events ({r['colour_events']} by colour), {r['stretches']} "
                        f"complete stretches in {rate_dps.shape[0] / rate_hz / 60:.0f} min")
            else:
                r = nudged_windows(rate_dps, rate_hz, profile, a.nudge, "xyz".index(a.axis), a.start_s)
                res[key] = r
                line = (f"{a.nudge:g} deg/s on {a.axis} from {a.start_s:g} s seen in {r['seen']} of "
                        f"{r['windows']} warm-ups")
            if not a.json:
                out(f"{key:36s} {line}")
    if a.json:
        out(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
