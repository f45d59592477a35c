"""Fusion of several IMUs, measured: white noise against one sensor, the lab and field
scenarios on the fused output, and injected faults.

``python -m gyrod.lab.fusion_eval`` prints every figure (``--help`` for the parts).

Sensors.  ``real``: the three static ADIS16405 runs of the shared data (``imu1`` / ``imu2`` /
``imu3_100hz.csv.gz``, three independent sensors of one model: a natural 3-IMU array, real noise
and real bias; time is the sample index, so the three are sampled together); ``sim``: seeded
white noise of the ADIS16405's level (0.38 deg/s) plus a constant bias per sensor and axis.
The true rate (:func:`gyrod.lab.evaluate.make_truth`, one scenario on every axis) is added to
each sensor's noise; every sensor has its own pipeline (``gyrod.fusion.MultiImu``).

Figures:

* **noise**: method ``none`` (bias removal only, so the output noise is the sensor's): the
  standard deviation and the Allan deviation at 1 s (the angle random walk) of the error of the
  fused output against the best single sensor's; the expectation is 1/sqrt(N).
* **scenarios**: method ``ms-rate`` (the default), RMS error of the fused output and of each
  single sensor on the scored part of each scenario.
* **faults** (:class:`Fault`): one sensor stuck (its reading held), railed (at its range),
  with a drift step, NaN, or silent (dropout), from ``FAULT_T0_S`` of the scored part for
  ``FAULT_S``; scored on a 0.5 s rolling RMS of the error: its peak during the fault against
  the single (healthy) sensor's RMS error over the fault, the time from the fault to the vote,
  and the time after which the fused output stays within ``RETURN_DPS`` of the fusion of
  the other two sensors alone (the fused level without the faulty sensor).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.fusion import FusedBlock, FusionSettings, MultiImu, Vote
from gyrod.lab.evaluate import STILL_S, make_truth, shared_data_dir
from gyrod.pipeline import Notice, OutputBlock, PipelineSettings
from gyrod.samples import DEG_PER_RAD, RAD_PER_DEG, SampleBlock

FloatArray = npt.NDArray[np.float64]
RUNS = ("adis16405/imu1_100hz.csv.gz", "adis16405/imu2_100hz.csv.gz", "adis16405/imu3_100hz.csv.gz")
SIM_SIGMA_DPS = 0.38
RANGE_DPS = 300.0  # the ADIS16405's measurement range (+-300 deg/s)
FAULT_T0_S = 40.0  # into the scored part
FAULT_S = 20.0
ROLL_S = 0.5
_FAULT_BITS = int(Vote.SILENT | Vote.NOT_FINITE | Vote.RAILED | Vote.STUCK | Vote.DISAGREE)
RETURN_DPS = 0.01
FAULTS = ("stuck", "railed", "railed-unknown-range", "drift", "nan", "dropout")


@dataclass(frozen=True, slots=True)
class Fault:
    """``kind`` (one of :data:`FAULTS`) on ``sensor`` from ``t0_s`` for ``dur_s`` (s of the
    whole run); ``value_dps`` the drift step."""

    kind: str
    sensor: int = 0
    t0_s: float = STILL_S + FAULT_T0_S
    dur_s: float = FAULT_S
    value_dps: float = 2.0


@dataclass
class ArrayRun:
    """One run: ``fused_dps`` and ``single_dps`` (N, n, 3) on the sample grid (NaN where
    nothing was output), the fusion's counters and notices, the votes (n, N)."""

    fs: float
    truth_dps: FloatArray
    fused_dps: FloatArray
    single_dps: FloatArray
    votes: npt.NDArray[np.uint32]
    counters: dict[str, int]
    notices: list[Notice] = field(default_factory=list)


def load_real(seconds: float, offset_s: float = 0.0) -> tuple[list[FloatArray], float]:
    """The three ADIS16405 runs (deg/s, (n, 3) each) from ``offset_s`` for ``seconds``."""
    from gyrod.replay import load_noise_dps  # noqa: PLC0415

    out = []
    fs = 100.0
    for rel in RUNS:
        r, fs, _ = load_noise_dps(shared_data_dir() / rel)
        a = int(round(offset_s * fs))
        out.append(r[a : a + int(round(seconds * fs))])
    return out, fs


def simulate(n_sensors: int, seconds: float, fs: float = 100.0, seed: int = 0,
             sigma_dps: float = SIM_SIGMA_DPS) -> list[FloatArray]:
    """Seeded independent white noise plus a constant bias (N(0, 0.4) deg/s) per sensor and axis."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * fs))
    return [rng.normal(0.0, sigma_dps, (n, 3)) + rng.normal(0.0, 0.4, 3) for _ in range(n_sensors)]


def inject(z_dps: FloatArray, fault: Fault, fs: float) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """The sensor's input with ``fault`` and the mask of samples it delivers (dropout: none
    over the fault)."""
    z = z_dps.copy()
    a, b = int(round(fault.t0_s * fs)), int(round((fault.t0_s + fault.dur_s) * fs))
    keep = np.ones(z.shape[0], bool)
    if fault.kind == "stuck":
        z[a:b] = z[a - 1]
    elif fault.kind.startswith("railed"):
        z[a:b] = RANGE_DPS
    elif fault.kind == "drift":
        z[a:] += fault.value_dps
    elif fault.kind == "nan":
        z[a:b] = np.nan
    elif fault.kind == "dropout":
        keep[a:b] = False
    else:
        raise ValueError(f"unknown fault {fault.kind!r} (want one of {', '.join(FAULTS)})")
    return z, keep


def _grid(blocks: list[OutputBlock] | list[FusedBlock], n: int, period_us: int) -> FloatArray:
    out = np.full((n, 3), np.nan)
    for b in blocks:
        idx = (b.t_us // period_us).astype(np.int64)
        ok = (idx >= 0) & (idx < n)
        out[idx[ok]] = b.rate_rad_s[ok] * DEG_PER_RAD
    return out


def run_array(noise_dps: list[FloatArray], truth_dps: FloatArray, fs: float, method: str = "ms-rate",
              fault: Fault | None = None, fusion: FusionSettings | None = None, block: int = 100) -> ArrayRun:
    """Every sensor's noise plus the truth through its own pipeline, and the fusion."""
    n_s = len(noise_dps)
    n = truth_dps.shape[0]
    period_us = int(round(1e6 / fs))
    t_us = np.arange(n, dtype=np.int64) * period_us
    zs, keeps = [], []
    for i, z in enumerate(noise_dps):
        zi = z[:n] + truth_dps
        keep = np.ones(n, bool)
        if fault is not None and fault.sensor == i:
            zi, keep = inject(zi, fault, fs)
        zs.append(zi * RAD_PER_DEG)
        keeps.append(keep)
    settings = fusion or FusionSettings(n_s)
    multi = MultiImu(PipelineSettings(method=method, warmup_s=STILL_S, refit_in_thread=False), settings)
    fused: list[FusedBlock] = []
    singles: list[list[OutputBlock]] = [[] for _ in range(n_s)]
    votes = np.zeros((n, n_s), np.uint32)
    notices: list[Notice] = []

    def take(fb: FusedBlock | None) -> None:
        if fb is not None and len(fb):
            fused.append(fb)
            idx = fb.t_us // period_us
            votes[idx] = fb.votes

    for k in range(0, n, block):
        blocks = []
        for i in range(n_s):
            sl = slice(k, min(k + block, n))
            kp = keeps[i][sl]
            blocks.append(SampleBlock.build(t_us[sl][kp], zs[i][sl][kp]))
        take(multi.process(blocks))
        for i, o in enumerate(multi.last_outputs):
            if o is not None:
                singles[i].append(o)
        notices += multi.pop_notices()
    take(multi.finish())
    notices += multi.pop_notices()
    multi.close()
    single = np.stack([_grid(s, n, period_us) for s in singles])
    return ArrayRun(fs, truth_dps, _grid(fused, n, period_us), single, votes, multi.fusion.counters.as_dict(),
                    notices)


def _adev1(e: FloatArray, fs: float) -> float:
    import allantools  # noqa: PLC0415

    _, dev, _, _ = allantools.oadev(e, rate=fs, data_type="freq", taus=np.array([1.0]))
    return float(dev[0])


def noise_figures(run: ArrayRun, scored_from_s: float = STILL_S + 10.0) -> dict[str, Any]:
    """Std and ADEV(1 s) of the error (deg/s) of the fused output and of each single sensor,
    per axis, over the scored part; ``ratio_*`` fused over the best single (per axis)."""
    a = int(round(scored_from_s * run.fs))
    ef = (run.fused_dps - run.truth_dps)[a:]
    es = (run.single_dps - run.truth_dps[None])[:, a:]
    res: dict[str, Any] = {"fused_std": np.nanstd(ef, axis=0), "single_std": np.nanstd(es, axis=1)}
    res["fused_adev1"] = np.array([_adev1(ef[:, x], run.fs) for x in range(3)])
    res["single_adev1"] = np.array([[_adev1(es[i, :, x], run.fs) for x in range(3)] for i in range(es.shape[0])])
    res["ratio_std"] = res["fused_std"] / res["single_std"].min(axis=0)
    res["ratio_std_mean"] = res["fused_std"] / res["single_std"].mean(axis=0)
    res["ratio_adev1"] = res["fused_adev1"] / res["single_adev1"].mean(axis=0)
    return res


def _rolling_rms(e: FloatArray, win: int) -> FloatArray:
    """RMS over the axes and a trailing window of ``win`` samples (NaN counted as 0 error: an
    output that is missing is scored by its absence elsewhere)."""
    sq = np.nan_to_num(np.square(e)).mean(axis=1)
    c = np.concatenate([[0.0], np.cumsum(sq)])
    out = np.full(sq.shape[0], np.nan)
    out[win - 1 :] = np.sqrt((c[win:] - c[:-win]) / win)
    return out


def fault_figures(run: ArrayRun, rest: ArrayRun, fault: Fault, healthy: int) -> dict[str, float]:
    """See the module docstring: ``peak_ratio`` (peak rolling RMS error of the fused output
    during the fault over the healthy single sensor's RMS error there), ``vote_s`` (fault to
    vote; NaN: no vote), ``return_s`` (fault to the time after which the fused output stays
    within 0.01 deg/s of ``rest``, the fusion of the other sensors alone: the level it can
    return to with one sensor gone)."""
    fs = run.fs
    a, b = int(round(fault.t0_s * fs)), int(round((fault.t0_s + fault.dur_s) * fs))
    win = int(round(ROLL_S * fs))
    ef = _rolling_rms(run.fused_dps - run.truth_dps, win)[a:b]
    es = run.single_dps[healthy] - run.truth_dps
    single_rms = float(np.sqrt(np.nanmean(np.square(es[a:b]))))
    rest_rms = float(np.sqrt(np.nanmean(np.square((rest.fused_dps - rest.truth_dps)[a:b]))))
    voted = np.flatnonzero(run.votes[a:b, fault.sensor] & _FAULT_BITS)
    d = np.abs(np.nan_to_num(run.fused_dps[a:b] - rest.fused_dps[a:b], nan=1e9)).max(axis=1)
    above = np.flatnonzero(d > RETURN_DPS)
    return {
        "peak_ratio": float(np.nanmax(ef) / single_rms),
        "peak_dps": float(np.nanmax(ef)),
        "single_rms_dps": single_rms,
        "rest_fused_rms_dps": rest_rms,
        "vote_s": float(voted[0] / fs) if voted.size else math.nan,
        "return_s": float((above[-1] + 1) / fs) if above.size else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gyrod.lab.fusion_eval", description=__doc__.split("\n")[0])
    ap.add_argument("--sensors", choices=("real", "sim", "both"), default="both")
    ap.add_argument("--parts", default="noise,scenarios,faults", help="noise, scenarios, faults (comma list)")
    ap.add_argument("--scored-s", type=float, default=300.0, help="scored seconds after the 60 s warm-up")
    ap.add_argument("--scenarios", default="static,steps,rot0.5,sin0.2,sin2,vehicle,knock,vib13,vib-broadband")
    ap.add_argument("--fault-scenario", default="sin0.2", help="true rate during the fault runs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    seconds = STILL_S + args.scored_s
    kinds = ["real", "sim"] if args.sensors == "both" else [args.sensors]
    w = sys.stdout.write
    for kind in kinds:
        if kind == "real":
            noise, fs = load_real(seconds)
        else:
            fs = 100.0
            noise = simulate(3, seconds, fs, args.seed)
        n = int(round(seconds * fs))
        w(f"== sensors: {kind} (3 x ADIS16405{' runs 1-3' if kind == 'real' else ' level, simulated'}), "
          f"{fs:g} Hz, {seconds:g} s\n")
        if "noise" in parts:
            truth = np.zeros((n, 3))
            r = run_array(noise, truth, fs, method="none")
            f = noise_figures(r)
            w("noise (method none, static): error std deg/s x y z\n")
            w(f"  fused        {_fmt(f['fused_std'])}   ADEV(1 s) {_fmt(f['fused_adev1'], 4)}\n")
            for i in range(3):
                w(f"  single {i}     {_fmt(f['single_std'][i])}   ADEV(1 s) {_fmt(f['single_adev1'][i], 4)}\n")
            w(f"  ratio fused/best single std {_fmt(f['ratio_std'])}; fused/mean single: std "
              f"{_fmt(f['ratio_std_mean'])}, ADEV(1 s) {_fmt(f['ratio_adev1'])}  "
              f"(1/sqrt(3) = {1 / math.sqrt(3):.3f})\n")
        if "scenarios" in parts:
            w("scenarios (method ms-rate): RMS error deg/s over the 3 axes, scored part\n")
            w(f"  {'scenario':14s} {'fused':>7s} {'single0':>8s} {'single1':>8s} {'single2':>8s} {'fused/best':>10s}\n")
            for sc in args.scenarios.split(","):
                truth = np.stack([make_truth(sc, n, fs, seed=args.seed + ax) for ax in range(3)], axis=1)
                r = run_array(noise, truth, fs)
                a = int(round(STILL_S * fs))
                ef = float(np.sqrt(np.nanmean(np.square(r.fused_dps[a:] - truth[a:]))))
                es = [float(np.sqrt(np.nanmean(np.square(r.single_dps[i, a:] - truth[a:])))) for i in range(3)]
                ratio = f"{ef / min(es):10.3f}" if min(es) > 0 else f"{'-':>10s}"
                w(f"  {sc:14s} {ef:7.4f} {es[0]:8.4f} {es[1]:8.4f} {es[2]:8.4f} {ratio}\n")
        if "faults" in parts:
            truth = np.stack([make_truth(args.fault_scenario, n, fs, seed=args.seed + ax) for ax in range(3)], axis=1)
            base = FusionSettings(3, range_rad_s=(RANGE_DPS * RAD_PER_DEG,) * 3)
            rest = run_array(noise[1:], truth, fs, fusion=FusionSettings(2, range_rad_s=base.range_rad_s[1:]
                                                                       if base.range_rad_s else None))
            w(f"faults on IMU 0 ({args.fault_scenario}, method ms-rate, {FAULT_S:g} s from {FAULT_T0_S:g} s into "
              f"the scored part; ranges +-{RANGE_DPS:g} deg/s known unless said)\n")
            w(f"  {'fault':22s} {'vote s':>7s} {'peak dps':>9s} {'single':>7s} {'peak/single':>11s} "
              f"{'return s':>9s} {'2-IMU rms':>9s}\n")
            for kind_f in FAULTS:
                fault = Fault(kind_f)
                fus = replace(base, range_rad_s=None) if kind_f == "railed-unknown-range" else base
                r = run_array(noise, truth, fs, fault=fault, fusion=fus)
                g = fault_figures(r, rest, fault, healthy=1)
                w(f"  {kind_f:22s} {g['vote_s']:7.2f} {g['peak_dps']:9.3f} {g['single_rms_dps']:7.3f} "
                  f"{g['peak_ratio']:11.2f} {g['return_s']:9.2f} {g['rest_fused_rms_dps']:9.3f}\n")
        sys.stdout.flush()
    return 0


def _fmt(v: Any, nd: int = 3) -> str:
    return " ".join(f"{float(x):.{nd}f}" for x in np.ravel(v))


if __name__ == "__main__":
    raise SystemExit(main())
