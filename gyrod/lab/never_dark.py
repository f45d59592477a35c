"""What goes out before a model exists, measured on a recording.

``python -m gyrod.lab.never_dark LOG [--seconds S] [--warmup-s S] [--sensor NAME] [--method NAME]``
replays the first ``S`` seconds of ``LOG`` through the pipeline (as ``gyrod --replay`` does,
blocks of 256 samples) and prints, as JSON: the samples in and out, the samples and share per
output mode, the first second's output (the bias removed and the mean output, deg/s), and at
identification the sample, the bias change per axis and the change of the mean output over
``--window-s`` either side (deg/s), against what the noise of those means allows (4 standard
errors of a difference).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from gyrod.pipeline import OutputBlock, Pipeline, PipelineSettings
from gyrod.replay import open_log
from gyrod.samples import DEG_PER_RAD, SampleBlock, SampleFlag

BLOCK = 256


def measure(path: str, seconds: float, warmup_s: float, sensor: str, method: str, window_s: float) -> dict[str, Any]:
    """The figures the module docstring lists, for the first ``seconds`` of ``path``."""
    log = open_log(path, block_size=4096)
    parts: list[SampleBlock] = []
    t_end: int | None = None
    for b in log:
        if not len(b):
            continue
        if t_end is None:
            t_end = int(b.t_us[0]) + int(seconds * 1e6)
        parts.append(b.slice(0, int(np.searchsorted(b.t_us, t_end))))
        if b.t_us[-1] >= t_end:
            break
    block = SampleBlock.concat(parts)
    p = Pipeline(PipelineSettings(method=method, warmup_s=warmup_s, sensor=sensor, refit_s=1e9, axes=None))
    p.set_axes(tuple(log.axes))
    outs = [o for i in range(0, len(block), BLOCK) if (o := p.process(block.slice(i, i + BLOCK))) is not None]
    p.wait_refit()
    p.finish()
    p.close()
    out = OutputBlock.concat(outs)
    c = p.counters
    axes = out.present
    unmod = (out.flags & np.uint32(SampleFlag.UNMODELLED)) != 0
    first = out.t_us < out.t_us[0] + 1_000_000
    res: dict[str, Any] = {
        "log": path, "seconds": seconds, "samples_in": c.samples_in, "samples_out": c.samples_out,
        "modes": {"unmodelled": c.unmodelled_out, "saved_model": c.saved_model_out,
                  "filtered": c.samples_out - c.unmodelled_out - c.saved_model_out},
        "share_unmodelled": c.unmodelled_out / max(c.samples_out, 1),
        "first_second": {
            "samples_out": int(first.sum()),
            "bias_removed_dps": {"xyz"[a]: float(out.axes[a].bias_rad_s[first].mean() * DEG_PER_RAD)  # type: ignore[union-attr]
                                 for a in axes},
            "mean_out_dps": {"xyz"[a]: float(np.nanmean(out.rate_rad_s[first, a]) * DEG_PER_RAD) for a in axes},
        },
        "reason": p.warmup_reason,
    }
    k = int(np.count_nonzero(unmod))
    if 0 < k < len(out):
        rate_hz = p.rate_hz
        w = max(int(window_s * rate_hz), 1)
        jump = {}
        for a in axes:
            ax = out.axes[a]
            assert ax is not None
            d_bias = float(ax.bias_rad_s[k] - ax.bias_rad_s[k - 1]) * DEG_PER_RAD
            before = float(np.nanmean(out.rate_rad_s[max(k - w, 0):k, a])) * DEG_PER_RAD
            after = float(np.nanmean(out.rate_rad_s[k:k + w, a])) * DEG_PER_RAD
            se = float(np.nanstd(block.rate_rad_s[:k, a])) * DEG_PER_RAD / np.sqrt(w)
            jump["xyz"[a]] = {"bias_change_dps": d_bias, "mean_change_dps": after - before,
                               "noise_allowance_dps": 4 * np.sqrt(2) * se,
                               "sample_step_dps": float(out.rate_rad_s[k, a] - out.rate_rad_s[k - 1, a]) * DEG_PER_RAD}
        res["identification"] = {"sample": k, "t_s": (int(out.t_us[k]) - int(out.t_us[0])) / 1e6,
                                 "window_s": window_s, "axes": jump}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gyrod.lab.never_dark", description=__doc__.split("\n\n")[0])
    ap.add_argument("log")
    ap.add_argument("--seconds", type=float, default=180.0)
    ap.add_argument("--warmup-s", type=float, default=60.0)
    ap.add_argument("--sensor", default="generic")
    ap.add_argument("--method", default="ms-rate")
    ap.add_argument("--window-s", type=float, default=10.0)
    a = ap.parse_args(argv)
    res = measure(a.log, a.seconds, a.warmup_s, a.sensor, a.method, a.window_s)
    sys.stdout.write(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
