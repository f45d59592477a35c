"""The slow refreshes of the rerun sink, run on its worker thread: the live Allan deviation
plot (octave ADEV at a bounded cost, the IEEE Std 952 fit, log-log geometry in a 2D view)
and the band reconstructions of the identification window.

Imported with :mod:`gyrod.outputs.rerun_sink` (so with ``--rerun`` only): it pulls in
:mod:`gyrod.analysis.allan` (scipy.optimize) at
start-up, not mid-run on the worker.  Every function here logs only to the recording it is
given, at the paths of :mod:`gyrod.outputs.rerun_layout`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr

from gyrod.analysis.allan import AllanDeviation, allan_deviation, fit_noise_terms
from gyrod.estimators.identify import MIN_WINDOW, decompose
from gyrod.outputs.rerun_layout import (
    ALLAN_COMP,
    ALLAN_FIT,
    ALLAN_GRID,
    ALLAN_GRID_LABELS,
    ALLAN_RAW,
    ALLAN_TERM,
    ALLAN_TERMS,
    AXES,
    BAND_NAMES,
    BANDS,
    COLOURS,
    DEG,
    RAW_GREY,
    SENSOR_TIMELINE,
    WALL_TIMELINE,
    send_scalars,
    time_columns,
)

BAND_POINTS = 1000  #: bands/...: at most this many min/max pairs per band and window
ALLAN_MIN_SAMPLES = 256
ALLAN_SHORT_SAMPLES = 4096  #: taus below ALLAN_AVERAGE periods: from the newest samples at the full rate
ALLAN_AVERAGE = 16  #: longer taus: from ALLAN_AVERAGE-sample averages of the whole buffer
GRID_LABEL_GREY = (140, 140, 140)
FIT_YELLOW = (240, 200, 60)


# -- Allan plot geometry (log-log in a 2D view) -------------------------------------------------
def _loglog(tau_s: npt.NDArray[np.float64], adev_dps: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Points of a log-log plot in a 2D view: x = log10(tau / s), y = -log10(adev / deg/s)
    (the 2D view's y axis points down, so larger deviations are drawn higher)."""
    ok = (tau_s > 0) & (adev_dps > 0) & np.isfinite(adev_dps)
    return np.column_stack([np.log10(tau_s[ok]), -np.log10(adev_dps[ok])])


GridLabels = tuple[list[npt.NDArray[np.float64]], npt.NDArray[np.float64], list[str], npt.NDArray[np.uint8]]


def _grid(x0: int, x1: int, y0: int, y1: int, comp_colour: tuple[int, int, int]) -> GridLabels:
    """Decade grid lines for decades x0..x1 (tau) and y0..y1 (adev), their labels (outside the
    grid: tau below it, adev left of it, so the two never meet at a corner) and a legend of the
    three curves right of the grid's top, where no curve is (the curves span x0..x1); the labels'
    colours (RGB rows) in the same order."""
    strips: list[npt.NDArray[np.float64]] = []
    pos: list[tuple[float, float]] = []
    labels: list[str] = []
    for d in range(x0, x1 + 1):
        strips.append(np.array([[d, -y1], [d, -y0]], np.float64))
        pos.append((d, -y0 + 0.22))
        labels.append(f"tau 1e{d} s")
    for d in range(y0, y1 + 1):
        strips.append(np.array([[x0, -d], [x1, -d]], np.float64))
        pos.append((x0 - 0.7, -d))
        labels.append(f"1e{d} deg/s")
    colours = [GRID_LABEL_GREY] * len(labels)
    legend = (("raw", RAW_GREY), ("compensated", comp_colour), ("fit (compensated)", FIT_YELLOW))
    for k, (name, colour) in enumerate(legend):
        pos.append((x1 + 0.75, -y1 + 0.25 * k))
        labels.append(name)
        colours.append(colour)
    return strips, np.array(pos, np.float64), labels, np.array(colours, np.uint8)


class AllanPlot:
    """The Allan deviation plot of one recording.  Remembers each axis's decade grid, which
    is logged again only when its range changes.  Not thread-safe: one worker calls it."""

    def __init__(self) -> None:
        self._grids: dict[str, tuple[int, int, int, int]] = {}

    def log(self, rec: rr.RecordingStream, raw: npt.NDArray[np.float64], comp: npt.NDArray[np.float64],
            rate_hz: float, t_us: int) -> None:
        """Log the raw and compensated curves of every axis (deg/s), their fits and the N, B, K
        table at sensor time ``t_us``; an axis with fewer than ``ALLAN_MIN_SAMPLES`` finite
        samples in either series is skipped."""
        times = time_columns(np.array([t_us], np.int64), np.array([time.time()]))
        rec.set_time(SENSOR_TIMELINE, duration=t_us * 1e-6)  # for rec.log (time context of this thread)
        rec.set_time(WALL_TIMELINE, timestamp=time.time())
        for a, axis in enumerate(AXES):
            curves = {}
            for name, data in (("raw", raw[:, a]), ("compensated", comp[:, a])):
                x = data[np.isfinite(data)] * DEG
                if x.size >= ALLAN_MIN_SAMPLES:
                    curves[name] = cheap_allan(x, rate_hz)
            if "raw" not in curves or "compensated" not in curves:
                continue
            text = [f"### Allan deviation, axis {axis}", "",
                    f"{curves['raw'].n_samples} raw / {curves['compensated'].n_samples} compensated samples "
                    f"at {rate_hz:.1f} Hz (newest {curves['raw'].duration_s:.0f} s)", "",
                    "| curve | N (deg/sqrt(h)) | B (deg/h) | K (deg/h^1.5) |", "|---|---|---|---|"]
            fits = {}
            for name, ad in curves.items():
                if not (ad.adev_dps > 0).any():
                    text.append(f"| {name} | constant over the window (ADEV 0) | | |")
                    continue
                try:
                    fits[name] = fit_noise_terms(ad)
                except ValueError:
                    continue
                f = fits[name]
                vals = [f.term(s).conventional for s in ("N", "B", "K")]
                text.append(f"| {name} | " + " | ".join(f"{v:.4g}" for v in vals) + " |")
            rr_raw, rr_comp = _loglog(curves["raw"].tau_s, curves["raw"].adev_dps), _loglog(
                curves["compensated"].tau_s, curves["compensated"].adev_dps)
            pts = np.vstack([rr_raw, rr_comp])
            x0, x1 = math.floor(pts[:, 0].min()), math.ceil(pts[:, 0].max())
            y0, y1 = math.floor(-pts[:, 1].max()), math.ceil(-pts[:, 1].min())
            if self._grids.get(axis) != (x0, x1, y0, y1):  # the decade grid only when its range changes
                self._grids[axis] = (x0, x1, y0, y1)
                strips, lpos, labels, lcolours = _grid(x0, x1, y0, y1, COLOURS[axis])
                rec.log(ALLAN_GRID.format(axis=axis), rr.LineStrips2D(strips, colors=(70, 70, 70),
                                                                      radii=rr.Radius.ui_points(0.5)))
                rec.log(ALLAN_GRID_LABELS.format(axis=axis),
                        rr.Points2D(lpos, labels=labels, radii=rr.Radius.ui_points(0.1), colors=lcolours))
            # no label on the curves: rerun draws a strip's label at its middle, where the raw and
            # compensated curves meet; the grid's legend names them, the N, B, K table gives the terms
            for path, pts_c, colour in ((ALLAN_RAW, rr_raw, RAW_GREY), (ALLAN_COMP, rr_comp, COLOURS[axis])):
                rec.log(path.format(axis=axis), rr.LineStrips2D([pts_c], colors=colour,
                                                                radii=rr.Radius.ui_points(1.5)))
            if "compensated" in fits:
                ad = curves["compensated"]
                tau = np.logspace(math.log10(ad.tau_s[0]), math.log10(ad.tau_s[-1]), 50)
                rec.log(ALLAN_FIT.format(axis=axis), rr.LineStrips2D(
                    [_loglog(tau, fits["compensated"].model_adev(tau))], colors=FIT_YELLOW,
                    radii=rr.Radius.ui_points(0.8)))
                f = fits["compensated"]
                for sym, term in (("N", "N_deg_rt_h"), ("B", "B_deg_h"), ("K", "K_deg_h15")):
                    send_scalars(rec, ALLAN_TERM.format(axis=axis, term=term), times,
                                 np.array([f.term(sym).conventional], np.float64))
            rec.log(ALLAN_TERMS.format(axis=axis), rr.TextDocument("\n".join(text), media_type="text/markdown"))


def log_bands(recording: rr.RecordingStream, t_us: npt.NDArray[np.int64], w: npt.NDArray[np.float64],
              newest_t_us: Callable[[], int]) -> None:
    """Log the band reconstructions (A4, D4..D1, deg/s, min/max-decimated to ``BAND_POINTS``
    pairs) of the identification window ``w`` (rad/s, one column per axis) at times ``t_us``;
    axes with fewer than ``MIN_WINDOW`` finite samples are skipped.  Wall times are placed
    back from now by the distance to ``newest_t_us()``, the sink's newest sensor time
    (read for every band, as it may move while the worker runs)."""
    for a, axis in enumerate(AXES):
        ok = np.isfinite(w[:, a])
        x, tx = w[ok, a], t_us[ok]
        if x.size < MIN_WINDOW:
            continue
        rec = decompose(x - x.mean())
        for b in BAND_NAMES:
            tt, vv = envelope(tx, rec[b] * DEG, BAND_POINTS)
            wall = np.asarray(time.time() - (newest_t_us() - tt) * 1e-6, np.float64)
            send_scalars(recording, BANDS.format(axis=axis, band=b), time_columns(tt, wall), vv)


def cheap_allan(rate_dps: npt.NDArray[np.float64], rate_hz: float) -> Any:
    """An octave Allan deviation (deg/s in, :class:`gyrod.analysis.allan.AllanDeviation` out) for the live
    plot at a bounded cost: taus below ``ALLAN_AVERAGE`` sample periods from the newest
    ``ALLAN_SHORT_SAMPLES`` samples (overlapping estimator at the full rate); longer taus from
    ``ALLAN_AVERAGE``-sample averages of the whole record (overlapping in steps of
    ``ALLAN_AVERAGE`` samples; within ~1 % of the fully overlapping estimate, checked in
    tests/test_rerun.py).  Records up to 2 x ``ALLAN_SHORT_SAMPLES`` go to
    :func:`gyrod.analysis.allan.allan_deviation` whole."""
    x = np.asarray(rate_dps, np.float64)
    n = x.shape[0]
    if n <= 2 * ALLAN_SHORT_SAMPLES:
        return allan_deviation(x, rate_hz)
    d = ALLAN_AVERAGE
    short = allan_deviation(x[-ALLAN_SHORT_SAMPLES:], rate_hz, [2**k / rate_hz for k in range(int(math.log2(d)))])
    m = (n // d) * d
    long = allan_deviation(x[n - m:].reshape(-1, d).mean(axis=1), rate_hz / d)
    clusters_long = m // np.maximum(np.rint(long.tau_s * rate_hz).astype(np.int64), 1)
    err_long = long.adev_dps / np.sqrt(2.0 * np.maximum(clusters_long - 1, 1))
    return AllanDeviation(np.concatenate([short.tau_s, long.tau_s]), np.concatenate([short.adev_dps, long.adev_dps]),
                          np.concatenate([short.adev_err_dps, err_long]), np.concatenate([short.n, long.n]),
                          np.concatenate([short.clusters, clusters_long]), float(rate_hz), n)


def envelope(t_us: npt.NDArray[np.int64], x: npt.NDArray[np.float64],
             pairs: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Min/max decimation for a plot: ``x`` cut into ``pairs`` buckets, each kept as its minimum
    and its maximum at their own times (in time order).  Shorter series are returned as they are."""
    n = x.shape[0]
    if n <= 2 * pairs:
        return t_us, x
    size = n // pairs
    m = size * pairs
    xb = x[:m].reshape(pairs, size)
    base = np.arange(pairs) * size
    i_min, i_max = base + xb.argmin(axis=1), base + xb.argmax(axis=1)
    idx = np.sort(np.concatenate([i_min, i_max]))
    return t_us[idx], x[idx]
