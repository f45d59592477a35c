"""Field scenarios that need the whole pipeline: a warm-up that is not still, a short still
start, an outage and a process restart in the middle of motion.

Each trial is real static noise of every axis the noise log has (one, two or three; an
absent axis is a NaN column, the pipeline is told the present ones) plus the same synthetic
truth on each axis,
fed to :class:`gyrod.pipeline.Pipeline` in blocks (``BLOCK`` samples) with sensor time in
integer microseconds, exactly as the daemon feeds it; ``restart`` exports the pipeline's state
and starts a new one from it (what ``--state-file`` does across a process restart).  Methods
with no warm-up of their own (raw, Fusion's bias correction) run on the same samples directly.

Scenarios (truth in deg/s, t in s from the first sample; total ``DURATION_S``):

``warmup-motion``  a 10 deg/s turn at 20-40 s (inside the default 60 s warm-up), then a
                   5 deg/s turn at 300-330 s; the event window is that turn.
``short-still``    still for 25 s only, then vehicle-like bouts (as ``vehicle`` in
                   :mod:`gyrod.lab.evaluate`); the event window is everything after 25 s.
``outage``         a bout of 2 deg/s + a 3 deg/s, 0.5 Hz sine at 200-300 s; samples of
                   240-250 s never arrive (cable, USB reset); the event window is 250-255 s.
``restart``        the same bout; the process stops at 240 s and restarts at 250 s from its
                   saved state; the event window is 250-255 s.

Metrics per axis: ``rms`` (deg/s, over samples that have an output from the end of the still
start on), ``missing`` (fraction of arrived samples there without output: warm-up, re-warm-up),
``gain`` (least-squares slope of output on truth in the event window; a missing output counts
as 0 there, so a daemon that says nothing gets gain 0, not a pass).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gyrod.errors import InputError
from gyrod.estimators.filtering import FloatArray
from gyrod.samples import ALL_AXES, AXES, DEG_PER_RAD, RAD_PER_DEG, SampleBlock

PIPELINE_SCENARIOS = ("warmup-motion", "short-still", "outage", "restart")
DURATION_S = 420.0
BLOCK = 100
PIPELINE_METHODS = ("none", "ms-fakf", "ms-rate")  # through the pipeline, warm-up included


@dataclass(frozen=True)
class FieldTrial:
    """Truth (n,) deg/s, the samples that never arrive, the restart point, the event window and
    where scoring starts (samples)."""

    scenario: str
    truth_dps: FloatArray
    lost: slice | None
    restart_at: int | None
    event: slice
    scored_from: int


def make_field_trial(scenario: str, rate_hz: float, seed: int = 0) -> FieldTrial:
    """The truth and events of ``scenario`` (see the module docstring)."""
    from gyrod.lab.evaluate import STILL_S, make_truth

    fs = rate_hz
    n = int(round(DURATION_S * fs))
    t = np.arange(n) / fs
    truth = np.zeros(n)

    def idx(s: float) -> int:
        return int(round(s * fs))

    if scenario == "warmup-motion":
        truth[(t >= 20) & (t < 40)] = 10.0
        truth[(t >= 300) & (t < 330)] = 5.0
        return FieldTrial(scenario, truth, None, None, slice(idx(300), idx(330)), idx(60))
    if scenario == "short-still":
        v = make_truth("vehicle", 2 * n, fs, seed)
        first = int(np.flatnonzero(v)[0])
        k = idx(25)
        truth[k:] = v[first : first + n - k]
        return FieldTrial(scenario, truth, None, None, slice(k, n), k)
    if scenario in ("outage", "restart"):
        bout = (t >= 200) & (t < 300)
        truth[bout] = 2.0 + 3.0 * np.sin(2 * np.pi * 0.5 * (t[bout] - 200))
        lost = slice(idx(240), idx(250))
        return FieldTrial(scenario, truth, lost, idx(240) if scenario == "restart" else None,
                          slice(idx(250), idx(255)), idx(STILL_S))
    raise ValueError(f"unknown scenario {scenario!r} (want one of {', '.join(PIPELINE_SCENARIOS)})")


def _blocks(z_rad_s: FloatArray, rate_hz: float, start: int, stop: int,
            axes: tuple[int, ...] = ALL_AXES) -> list[tuple[int, SampleBlock]]:
    out = []
    for i in range(start, stop, BLOCK):
        j = min(i + BLOCK, stop)
        t_us = np.rint(np.arange(i, j) * (1e6 / rate_hz)).astype(np.int64)
        out.append((i, SampleBlock.build(t_us, z_rad_s[i:j], axes=axes)))
    return out


def present_axes(z_dps: FloatArray) -> tuple[int, ...]:
    """The axes of an (n, 3) record that hold data (an absent axis is NaN throughout)."""
    return tuple(a for a in ALL_AXES if np.isfinite(z_dps[:, a]).any())


def run_pipeline(method: str, z_dps: FloatArray, rate_hz: float, trial: FieldTrial) -> FloatArray:
    """Output (n, 3) deg/s of ``method`` through the pipeline; NaN where nothing was output
    (and throughout for an axis ``z_dps`` does not have)."""
    from gyrod.pipeline import Pipeline, PipelineSettings

    n = z_dps.shape[0]
    z = z_dps * RAD_PER_DEG
    axes = present_axes(z_dps)
    settings = PipelineSettings(method=method, refit_in_thread=False, axes=axes)
    out = np.full((n, 3), np.nan)
    t_index: dict[int, int] = {}  # sensor time (us) -> sample index, to place outputs
    segments = [(0, n)] if trial.lost is None else [(0, trial.lost.start), (trial.lost.stop, n)]
    pipe = Pipeline(settings)
    try:
        for s0, s1 in segments:
            if trial.restart_at is not None and s0 == trial.lost.stop:  # type: ignore[union-attr]
                state = pipe.export_state()
                pipe.close()
                pipe = Pipeline(settings, saved=state)
            for i, block in _blocks(z, rate_hz, s0, s1, axes):
                t_index.update(zip(block.t_us.tolist(), range(i, i + len(block)), strict=True))
                o = pipe.process(block)
                if o is not None and len(o):
                    rows = np.array([t_index[t] for t in o.t_us.tolist()])
                    out[rows] = o.rate_rad_s * DEG_PER_RAD
    finally:
        pipe.close()
    return out


def run_direct(factory: Callable[..., Any], z_dps: FloatArray, rate_hz: float, trial: FieldTrial) -> FloatArray:
    """Output (n, 3) deg/s of a method with no warm-up of its own, on the samples that arrive
    (NaN throughout for an axis ``z_dps`` does not have)."""
    n = z_dps.shape[0]
    out = np.full((n, 3), np.nan)
    keep = np.ones(n, bool)
    if trial.lost is not None:
        keep[trial.lost] = False
    for a in present_axes(z_dps):
        m = factory(np.zeros(1), rate_hz)
        z = z_dps[keep, a] * RAD_PER_DEG
        out[keep, a] = m.process(z, np.ones(z.size, np.bool_)).rate_rad_s * DEG_PER_RAD
    return out


def score_field(out_dps: FloatArray, trial: FieldTrial) -> list[dict[str, float]]:
    """Per-axis metrics (see the module docstring)."""
    n = trial.truth_dps.size
    arrived = np.ones(n, bool)
    if trial.lost is not None:
        arrived[trial.lost] = False
    scored = arrived.copy()
    scored[: trial.scored_from] = False
    res = []
    for a in range(out_dps.shape[1]):
        o = out_dps[:, a]
        has = np.isfinite(o)
        e = (o - trial.truth_dps)[scored & has]
        tr = trial.truth_dps[trial.event]
        oe = np.where(has[trial.event], o[trial.event], 0.0)
        tc = tr - tr.mean()
        den = float(np.dot(tc, tc))
        if den > 1e-12:
            gain = float(np.dot(tc, oe - oe.mean()) / den)
        else:
            gain = float(np.mean(oe) / np.mean(tr)) if np.any(tr != 0) else math.nan
        res.append({"rms": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
                    "missing": float(1.0 - has[scored].mean()) if scored.any() else math.nan,
                    "gain": gain})
    return res


def evaluate_field(noise_dps: FloatArray, rate_hz: float, scenarios: list[str],
                   progress: Callable[[int], None] | None = None) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """{scenario: {method: per-axis metrics}} for the pipeline methods, raw and (where
    installed) Fusion, on the first ``DURATION_S`` of ``noise_dps`` (n, 3; an axis the log does
    not have NaN throughout): the metrics of each present axis, in x, y, z order, each with
    its ``axis`` name."""
    from gyrod.estimators import baselines as bl
    from gyrod.lab.evaluate import FusionBias, fusion_available

    n = int(round(DURATION_S * rate_hz))
    if noise_dps.shape[0] < n or noise_dps.shape[1] != len(AXES):
        raise InputError("noise", f"field scenarios need {n} samples of 3 axes ({DURATION_S:g} s), "
                         f"have {noise_dps.shape[0]}")
    present = present_axes(noise_dps[:n])
    if not present:
        raise InputError("noise", "no axis of the noise record holds data")
    direct: dict[str, Callable[..., Any]] = {"raw": lambda w, fs: bl.make_bias_removal(np.zeros(1), fs)}
    if fusion_available():
        direct["fusion"] = lambda w, fs: FusionBias(fs)
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    cols = list(present)

    def scored(out_dps: FloatArray, trial: FieldTrial) -> list[dict[str, Any]]:
        return [{"axis": AXES[a], **m} for a, m in zip(present, score_field(out_dps[:, cols], trial), strict=True)]

    done = 0
    for sc in scenarios:
        trial = make_field_trial(sc, rate_hz)
        z = noise_dps[:n] + trial.truth_dps[:, None]
        results[sc] = {}
        for name, fac in direct.items():
            results[sc][name] = scored(run_direct(fac, z, rate_hz, trial), trial)
        for name in PIPELINE_METHODS:
            results[sc][name] = scored(run_pipeline(name, z, rate_hz, trial), trial)
            done += 1
            if progress is not None:
                progress(done)
    return results


def format_field(results: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    """Text table: per scenario and method, RMS (pooled over axes), missing %, gain per axis."""
    first = next((axes for by_m in results.values() for axes in by_m.values()), [])
    names = "/".join(str(a.get("axis", "?")) for a in first) or "x/y/z"
    lines = [f"pipeline scenarios: RMS error deg/s (samples with output) | no output % | gain {names} in the event "
             "window"]
    for sc, by_m in results.items():
        lines.append(f"{sc}")
        for m, axes in by_m.items():
            rms = math.sqrt(float(np.mean([a["rms"] ** 2 for a in axes])))
            miss = 100.0 * float(np.mean([a["missing"] for a in axes]))
            gains = " ".join(f"{a['gain']:6.3f}" for a in axes)
            lines.append(f"  {m:<8} {rms:7.3f}  {miss:5.1f} %  {gains}")
    return lines
