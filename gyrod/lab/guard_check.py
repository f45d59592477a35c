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
``../shared/data``); ``--json`` for one JSON object.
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
    """The guard over the whole (n, 3) recording: motion events and complete stretches."""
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
    return {"motion_events": g.motion_events, "stretches": stretches}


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
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    logs = [Path(x) for x in a.logs] or [shared_data_dir() / x for x in DEFAULT_LOGS]
    res: dict[str, Any] = {}
    for path in logs:
        rate_dps, rate_hz, _ = load_noise_dps(path)
        for profile in SENSOR_PROFILES:
            key = f"{path.name} {profile}"
            if a.nudge is None:
                r = still_run(rate_dps, rate_hz, profile)
                res[key] = r
                line = (f"{r['motion_events']} motion events, {r['stretches']} complete stretches in "
                        f"{rate_dps.shape[0] / rate_hz / 60:.0f} min")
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
