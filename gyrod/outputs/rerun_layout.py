"""The rerun interface of gyrod's diagnostics: timelines, entity paths, colours, the
default blueprint and the static styling (``docs/rerun.md`` documents the same paths).

Everything a viewer (or a test reading a recording back) relies on is named here; the
sink (:mod:`gyrod.outputs.rerun_sink`) and its analysis worker
(:mod:`gyrod.outputs.rerun_analysis`) only send data to these paths.  Pure apart from
:func:`log_styling` and :func:`send_scalars`, which log to the recording they are given.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

AXES = ("x", "y", "z")
DEG = 180.0 / math.pi
SENSOR_TIMELINE = "sensor_time"  #: duration since the sensor's time zero (from ``t_us``)
WALL_TIMELINE = "wall_time"  #: wall clock (UTC timestamp)

# -- entity paths (the interface; docs/rerun.md) ---------------------------------------------
GYRO_RAW = "gyro/{axis}/raw"
GYRO_COMP = "gyro/{axis}/compensated"
FILTER_ALPHA = "filter/{axis}/alpha"
FILTER_INNOV = "filter/{axis}/innovation"
FILTER_INNOV_HI = "filter/{axis}/innovation/plus_3sigma"
FILTER_INNOV_LO = "filter/{axis}/innovation/minus_3sigma"
FILTER_BIAS = "filter/{axis}/bias"
FILTER_MOVING = "filter/{axis}/moving"
FILTER_R = "filter/{axis}/R"
BANDS = "bands/{axis}/{band}"
BAND_NAMES = ("A4", "D4", "D3", "D2", "D1")
MODEL_PARAM = "model/{axis}/{band}/{param}"  # param: a1, a2, q
MODEL_R = "model/{axis}/R"
MODEL_MEAN = "model/{axis}/mean"
ALLAN_RAW = "allan/{axis}/raw"
ALLAN_COMP = "allan/{axis}/compensated"
ALLAN_FIT = "allan/{axis}/fit"
ALLAN_GRID = "allan/{axis}/grid"
ALLAN_GRID_LABELS = "allan/{axis}/grid/labels"
ALLAN_TERMS = "allan/{axis}/terms"  # TextDocument; scalars below it
ALLAN_TERM = "allan/{axis}/terms/{term}"  # term: N_deg_rt_h, B_deg_h, K_deg_h15 (of the compensated curve)
HEALTH = "health/{name}"
HEALTH_NAMES = ("input_rate_hz", "output_rate_hz", "crc_errors", "resyncs", "gaps", "samples_missing",
                "saturated", "dropped", "reconnects", "mav_sent", "mav_dropped", "rerun_rows_dropped")
HEALTH_EVENTS = "health/events"

COLOURS = {"x": (230, 80, 70), "y": (80, 180, 90), "z": (70, 130, 230)}
RAW_GREY = (150, 150, 150)
BAND_COLOURS = {"A4": (220, 60, 60), "D4": (230, 160, 40), "D3": (90, 180, 90), "D2": (60, 150, 220),
                "D1": (170, 110, 220)}


def entity_paths(with_model: bool = True, with_r: bool = True) -> list[str]:
    """Every entity path this sink can log (``with_model`` / ``with_r``: the method has an
    AR(2) model / an R); the list the docs and tests check against."""
    paths: list[str] = []
    for a in AXES:
        paths += [GYRO_RAW.format(axis=a), GYRO_COMP.format(axis=a)]
        paths += [p.format(axis=a) for p in (FILTER_ALPHA, FILTER_INNOV, FILTER_INNOV_HI, FILTER_INNOV_LO,
                                              FILTER_BIAS, FILTER_MOVING)]
        if with_r:
            paths.append(FILTER_R.format(axis=a))
        paths += [BANDS.format(axis=a, band=b) for b in BAND_NAMES]
        if with_model:
            paths += [MODEL_PARAM.format(axis=a, band=b, param=p) for b in BAND_NAMES for p in ("a1", "a2", "q")]
            paths += [MODEL_R.format(axis=a), MODEL_MEAN.format(axis=a)]
        paths += [p.format(axis=a) for p in (ALLAN_RAW, ALLAN_COMP, ALLAN_FIT, ALLAN_GRID, ALLAN_GRID_LABELS,
                                              ALLAN_TERMS)]
        paths += [ALLAN_TERM.format(axis=a, term=t) for t in ("N_deg_rt_h", "B_deg_h", "K_deg_h15")]
    paths += [HEALTH.format(name=n) for n in HEALTH_NAMES] + [HEALTH_EVENTS]
    return paths


def time_columns(t_us: npt.NDArray[np.int64], wall: npt.NDArray[np.float64]) -> list[rr.TimeColumn]:
    """The two timelines of every row: sensor time (``t_us``, a duration) and wall time (s)."""
    return [rr.TimeColumn(SENSOR_TIMELINE, duration=t_us.astype("timedelta64[us]")),
            rr.TimeColumn(WALL_TIMELINE, timestamp=wall)]


def send_scalars(rec: rr.RecordingStream, path: str, times: list[rr.TimeColumn],
                 values: npt.NDArray[np.float64]) -> None:
    """One ``send_columns`` of scalars at ``path`` (one value per row of ``times``)."""
    rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))


# -- blueprint and styling ---------------------------------------------------------------------
def make_blueprint() -> rrb.Blueprint:
    """One tab per axis (raw vs compensated overlaid, filter internals under it, Allan plot and
    the identified bands beside it) and a health tab."""
    recent = rrb.VisibleTimeRanges(timeline=SENSOR_TIMELINE,
                                   start=rrb.TimeRangeBoundary.cursor_relative(seconds=-30.0),
                                   end=rrb.TimeRangeBoundary.cursor_relative())
    tabs: list[Any] = []
    for a in AXES:
        rate = rrb.TimeSeriesView(name=f"{a}: raw vs compensated (deg/s)", origin=f"gyro/{a}", time_ranges=recent,
                                  plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop))
        internals = rrb.Horizontal(
            rrb.TimeSeriesView(name=f"{a}: innovation +-3 sigma (deg/s)", origin=FILTER_INNOV.format(axis=a),
                               time_ranges=recent),
            rrb.Vertical(
                rrb.TimeSeriesView(name=f"{a}: bias (deg/s)", origin=FILTER_BIAS.format(axis=a)),
                rrb.TimeSeriesView(name=f"{a}: alpha", origin=FILTER_ALPHA.format(axis=a), time_ranges=recent)),
            rrb.Vertical(
                rrb.TimeSeriesView(name=f"{a}: moving (0/1)", origin=FILTER_MOVING.format(axis=a),
                                   time_ranges=recent),
                rrb.TimeSeriesView(name=f"{a}: R ((deg/s)^2)", origin=f"filter/{a}",
                                   contents=[f"+ {FILTER_R.format(axis=a)}", f"+ {MODEL_R.format(axis=a)}"])),
            column_shares=[2, 1, 1],
        )
        allan = rrb.Vertical(
            rrb.Spatial2DView(name=f"{a}: Allan deviation (log-log)", origin=f"allan/{a}",
                              contents=["+ $origin/**", f"- {ALLAN_TERMS.format(axis=a)}/**"]),
            rrb.TextDocumentView(name=f"{a}: N, B, K", origin=ALLAN_TERMS.format(axis=a), contents="+ $origin"),
            row_shares=[3, 1],
        )
        bands = rrb.TimeSeriesView(name=f"{a}: identification window bands (deg/s)", origin=f"bands/{a}")
        left = rrb.Vertical(rate, internals, row_shares=[3, 2])
        right = rrb.Vertical(allan, bands, row_shares=[3, 2])
        tabs.append(rrb.Horizontal(left, right, column_shares=[3, 2], name=f"axis {a}"))
    health = rrb.Vertical(
        rrb.Grid(*[rrb.TimeSeriesView(name=n, origin=HEALTH.format(name=n)) for n in HEALTH_NAMES], grid_columns=4),
        rrb.TextLogView(name="events", origin=HEALTH_EVENTS),
        row_shares=[3, 1], name="health",
    )
    model = rrb.Grid(*[rrb.TimeSeriesView(name=f"model {a}", origin=f"model/{a}") for a in AXES],
                     grid_columns=3, name="model")
    return rrb.Blueprint(rrb.Tabs(*tabs, health, model, active_tab=0),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=SENSOR_TIMELINE, state="collapsed"))


def _lines(rec: rr.RecordingStream, path: str, colour: tuple[int, int, int], name: str, width: float = 1.0) -> None:
    rec.log(path, rr.SeriesLines(colors=[colour], names=[name], widths=[width]), static=True)


def log_styling(rec: rr.RecordingStream) -> None:
    """Colours, names and units of every series, once, as static data."""
    for a in AXES:
        c = COLOURS[a]
        _lines(rec, GYRO_RAW.format(axis=a), RAW_GREY, f"{a} raw (deg/s)")
        _lines(rec, GYRO_COMP.format(axis=a), c, f"{a} compensated (deg/s)", 1.5)
        _lines(rec, FILTER_ALPHA.format(axis=a), c, f"{a} alpha (fuzzy R weight)")
        _lines(rec, FILTER_MOVING.format(axis=a), (120, 120, 120), f"{a} moving (0/1)")
        _lines(rec, FILTER_INNOV.format(axis=a), c, f"{a} innovation (deg/s)")
        _lines(rec, FILTER_INNOV_HI.format(axis=a), (200, 200, 200), "+3 sigma (theory)")
        _lines(rec, FILTER_INNOV_LO.format(axis=a), (200, 200, 200), "-3 sigma (theory)")
        _lines(rec, FILTER_BIAS.format(axis=a), c, f"{a} bias estimate (deg/s)", 1.5)
        _lines(rec, FILTER_R.format(axis=a), c, f"{a} R in force ((deg/s)^2)")
        _lines(rec, MODEL_R.format(axis=a), (120, 120, 120), f"{a} R identified ((deg/s)^2)")
        _lines(rec, MODEL_MEAN.format(axis=a), c, f"{a} window mean (deg/s)")
        for b in BAND_NAMES:
            _lines(rec, BANDS.format(axis=a, band=b), BAND_COLOURS[b], f"{b} (deg/s)")
            for p, unit in (("a1", ""), ("a2", ""), ("q", " ((deg/s)^2)")):
                _lines(rec, MODEL_PARAM.format(axis=a, band=b, param=p), BAND_COLOURS[b], f"{b} {p}{unit}")
        for t, unit in (("N_deg_rt_h", "deg/sqrt(h)"), ("B_deg_h", "deg/h"), ("K_deg_h15", "deg/h^1.5")):
            _lines(rec, ALLAN_TERM.format(axis=a, term=t), c, f"{a} {t.split('_')[0]} ({unit}, compensated)")
    units = {"input_rate_hz": "samples/s", "output_rate_hz": "samples/s", "rerun_rows_dropped": "rows"}
    for n in HEALTH_NAMES:
        _lines(rec, HEALTH.format(name=n), (90, 90, 90), f"{n} ({units.get(n, 'count')})")
