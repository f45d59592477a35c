"""``gyrod bench``: speed figures, each next to a reference measured in the same run.

* filter: gyrod's compiled ``ms-fakf`` block loop against filterpy's ``KalmanFilter``
  predict/update loop with the same Phi, Q, H, R, on the same data and model
  (us per sample per axis, and the ratio);
* identification (refit) time for 4,096- and 65,536-sample windows;
* ``--e2e``: the daemon end to end next to a bare forwarder and MAVProxy (when installed),
  with the machine named (see :mod:`gyrod.lab.e2e_bench`);
* ``--startup`` (alone): process start -> first HIGHRES_IMU out and resident memory, next to
  numpy alone and MAVProxy's idle memory when installed (see :mod:`gyrod.lab.startup_bench`).
"""

from __future__ import annotations

import argparse
import json
from functools import partial
from typing import Any

import numpy as np

from gyrod.console import err, out
from gyrod.estimators.identify import companion, identify, stationary_p
from gyrod.estimators.methods import make_method
from gyrod.lab.timing import best_time_s

TARGET_US = 0.5
TARGET_RATIO = 70.0
TARGET_REFIT_MS = 10.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gyrod bench",
        description="Benchmarks with a same-run reference. Figures are wall time on this machine.",
    )
    p.add_argument("--samples", type=int, default=200_000, help="samples for the filter loop (default 200000)")
    p.add_argument("--filterpy-samples", type=int, default=20_000, help="samples for filterpy (default 20000)")
    p.add_argument("--e2e", action="store_true",
                   help="also run the end-to-end pty -> daemon -> UDP benchmark (next to a bare pymavlink forwarder "
                        "and MAVProxy when installed; names the machine)")
    p.add_argument("--rerun", action="store_true", help="also measure the rerun logging cost per sample")
    p.add_argument("--soak", action="store_true", help="also run the 1,000,000-sample soak (memory, throughput)")
    p.add_argument("--startup", action="store_true",
                   help="only the start-up figures: process start -> first HIGHRES_IMU out with a saved state, "
                        "resident memory (idle, streaming, 20 s replay), next to MAVProxy's idle memory when installed")
    p.add_argument("--hotpath", action="store_true",
                   help="also time the compiled hot-path kernels (serial decoder, HIGHRES_IMU encoder, RAW_IMU "
                        "parser) against the Python path, per frame")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def _data(n: int) -> np.ndarray:
    rng = np.random.default_rng(2009)
    return 0.007 + rng.normal(0, 0.005, n) + np.cumsum(rng.normal(0, 2e-6, n))



def bench_filter(n: int, n_ref: int) -> dict[str, float]:
    from filterpy.kalman import KalmanFilter  # noqa: PLC0415 (test extra)
    from scipy.linalg import block_diag  # noqa: PLC0415

    z = _data(max(n, n_ref))
    method = make_method("ms-fakf", z[:4096], 100.0)
    ok = np.ones(n, np.bool_)
    method.process(z[:10], ok[:10])  # compile / load the cache outside the timing
    t_gyrod = best_time_s(lambda: method.process(z[:n], ok)) / n
    model = method.model
    nb = len(model.bands)
    kf = KalmanFilter(dim_x=2 * nb, dim_z=1)
    kf.F = block_diag(*[companion(b) for b in model.bands])
    kf.Q = np.diag(np.ravel([[b.q, 0.0] for b in model.bands]))
    kf.H = np.tile([1.0, 0.0], nb).reshape(1, -1)
    kf.P = stationary_p(model)
    zz = z[:n_ref] - model.mean

    def loop() -> None:
        for zk in zz:
            kf.predict()
            kf.update(zk, R=model.R)

    t_ref = best_time_s(loop, repeat=2) / n_ref
    return {"gyrod_us_per_sample_axis": t_gyrod * 1e6, "filterpy_us_per_sample_axis": t_ref * 1e6,
            "ratio": t_ref / t_gyrod}


def bench_refit() -> dict[str, float]:
    """Identification of one axis from a still window: the paper's (``ms-fakf``) and the
    default ``ms-rate``'s (``RateFilter.fit``, what a refit runs per axis), ms."""
    from gyrod.estimators.ratekf import make_rate_filter  # noqa: PLC0415

    z = _data(65_536)
    identify(z[:4096], 100.0)
    res = {f"refit_ms_{n}": best_time_s(partial(identify, z[:n], 100.0)) * 1e3 for n in (4096, 65_536)}
    f = make_rate_filter(z[:4096], 100.0)
    f.fit(z[:4096])
    for n in (4096, 65_536):
        res[f"ms_rate_refit_ms_{n}"] = best_time_s(partial(f.fit, z[:n])) * 1e3
    return res


def run(args: argparse.Namespace) -> int:
    res: dict[str, Any] = {}
    if args.startup:
        from gyrod.lab.startup_bench import bench_startup, report_lines  # noqa: PLC0415

        res["startup"] = bench_startup(progress=not args.json)
        if args.json:
            out(json.dumps(res))
        else:
            for line in report_lines(res["startup"]):
                out(line)
        return 0
    if not args.json:
        err("gyrod bench: filter loop (gyrod vs filterpy)...")
    res["filter"] = bench_filter(args.samples, args.filterpy_samples)
    res["refit"] = bench_refit()
    from gyrod.lab.ratekf_bench import bench_ratekf  # noqa: PLC0415

    res["ms_rate"] = bench_ratekf()
    if args.rerun:
        from gyrod.lab.rerun_bench import bench_rerun  # noqa: PLC0415

        res["rerun"] = bench_rerun()
    if args.soak:
        from gyrod.lab.soak import bench_soak  # noqa: PLC0415

        res["soak"] = bench_soak()
    if args.e2e:
        from gyrod.lab.e2e_bench import bench_e2e  # noqa: PLC0415

        res["e2e"] = bench_e2e(progress=not args.json)
    if args.hotpath:
        from gyrod.lab.hotpath_bench import bench_hotpath  # noqa: PLC0415

        res["hotpath"] = bench_hotpath(None if args.json else out)
    if args.json:
        out(json.dumps(res))
        return 0
    f, r = res["filter"], res["refit"]
    out(f"filter step  gyrod ms-fakf {f['gyrod_us_per_sample_axis']:.3f} us/sample/axis "
        f"(target <= {TARGET_US}); filterpy KalmanFilter {f['filterpy_us_per_sample_axis']:.1f} us; "
        f"ratio {f['ratio']:.0f}x (target >= {TARGET_RATIO:.0f}x)")
    out(f"refit        ms-fakf 4,096 samples {r['refit_ms_4096']:.2f} ms; 65,536 samples "
        f"{r['refit_ms_65536']:.2f} ms (target <= {TARGET_REFIT_MS:.0f} ms); ms-rate (the default) "
        f"{r['ms_rate_refit_ms_4096']:.2f} / {r['ms_rate_refit_ms_65536']:.2f} ms, per axis")
    m = res["ms_rate"]
    out(f"ms-rate      us/sample/axis: rest {m['ms_rate_rest_us']:.2f}, motion {m['ms_rate_motion_us']:.2f}, "
        f"motion + vibration line {m['ms_rate_motion_line_us']:.2f}, broadband pass-through "
        f"{m['ms_rate_broadband_us']:.2f}; ms-fakf same run {m['ms_fakf_us']:.2f} "
        f"(line case {m['ratio_motion_line_to_ms_fakf']:.1f}x)")
    if "rerun" in res:
        out("rerun        " + ", ".join(f"{k} {v:.3g}" for k, v in res["rerun"].items()))
    if "soak" in res:
        out("soak         " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                     for k, v in res["soak"].items()))
    if "e2e" in res:
        from gyrod.lab.e2e_bench import report_lines  # noqa: PLC0415

        for line in report_lines(res["e2e"]):
            out(line)
    return 0
