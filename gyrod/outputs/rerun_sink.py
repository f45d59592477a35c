"""Live diagnostics in rerun (``--rerun``): the daemon's sink for a viewer a gyro engineer keeps open.

Modes (``cfg.rerun``, see :mod:`gyrod.config`):

* ``spawn``: start the native viewer (``rerun``) with ``SPAWN_MEMORY_LIMIT`` and stream to it.
* ``connect[=URL]``: stream to a viewer that is already running (default
  ``rerun+http://127.0.0.1:9876/proxy``).  The viewer's TCP port is probed on a background
  thread (``PROBE_TIMEOUT_S``, every ``PROBE_PERIOD_S``); nothing is handed to rerun while it
  is absent (the SDK would block ~5 s and then buffer without bound), the daemon says so once,
  counts the rows it dropped, and starts streaming when a viewer appears.
* ``save=FILE.rrd``: write a recording (no footer, so memory stays bounded; a killed daemon
  leaves a readable file).
* ``serve[=PORT]``: a gRPC server plus the web viewer (URL on 127.0.0.1; rerun 0.41 binds both
  on 0.0.0.0 with no option to narrow it) (web viewer on PORT,
  default 9090; gRPC on PORT + 1, default 9876 when PORT is not given); the URL to open is
  printed.  The server keeps at most ``SERVE_MEMORY_LIMIT`` for late viewers.

What is logged, and the decimation, are documented with the entity paths in ``docs/rerun.md``;
the path constants below are that interface.  Cost: :meth:`RerunSink.write` only keeps a
reference to the block; every ``FLUSH_PERIOD_S`` (or ``FLUSH_ROWS``) the buffered blocks are
concatenated and sent with one ``send_columns`` per entity.  The Allan deviation and the band
reconstructions run on one worker thread (a refresh is skipped while the previous one runs).
``bench_rerun()`` measures the CPU per sample against the same pipeline without rerun.
"""

from __future__ import annotations

import logging
import math
import socket
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

# imported here, not on the worker at the first refresh: gyrod.analysis.allan pulls in allantools and
# scipy.optimize (~50 MB resident, measured), which must be paid at start-up, not mid-run
from gyrod.analysis.allan import AllanDeviation, allan_deviation, fit_noise_terms
from gyrod.console import err
from gyrod.errors import ConfigError
from gyrod.estimators.identify import MIN_WINDOW, decompose
from gyrod.pipeline import OutputBlock
from gyrod.ring import RingBuffer

log = logging.getLogger("gyrod.rerun")

AXES = ("x", "y", "z")
DEG = 180.0 / math.pi
SENSOR_TIMELINE = "sensor_time"  #: duration since the sensor's time zero (from ``t_us``)
WALL_TIMELINE = "wall_time"  #: wall clock (UTC timestamp)

# -- bounds and periods ---------------------------------------------------------------------
FLUSH_PERIOD_S = 0.1  #: wall time between two sends of the buffered blocks
FLUSH_ROWS = 8192  #: ... or as soon as this many samples are buffered
GYRO_MAX_HZ = 1000.0  #: gyro/{axis}/raw|compensated: every sample up to this rate, decimated above
FILTER_MAX_HZ = 100.0  #: filter/...: every k-th sample, k = ceil(rate / FILTER_MAX_HZ)
BAND_POINTS = 1000  #: bands/...: at most this many min/max pairs per band and window
ALLAN_PERIOD_S = 10.0  #: wall time between two Allan refreshes (~20 ms CPU each: 2 us/sample at 1 kHz)
ALLAN_MIN_SAMPLES = 256
ALLAN_SHORT_SAMPLES = 4096  #: taus below ALLAN_AVERAGE periods: from the newest samples at the full rate
ALLAN_AVERAGE = 16  #: longer taus: from ALLAN_AVERAGE-sample averages of the whole buffer
ALLAN_MAX_SAMPLES = 65_536  #: newest samples used (fixed-size buffer of compensated rates)
HEALTH_PERIOD_S = 1.0  #: wall time between two health/... rows
SPAWN_MEMORY_LIMIT = "1GB"  #: native viewer: drops the oldest data beyond this
SERVE_MEMORY_LIMIT = "512MiB"  #: gRPC server: buffer kept for late viewers
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
PROBE_TIMEOUT_S = 0.3
PROBE_PERIOD_S = 5.0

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


# -- spec ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RerunSpec:
    """A parsed ``--rerun`` value: ``mode`` and its argument (URL, file or port)."""

    mode: str
    url: str = DEFAULT_CONNECT_URL
    path: str = ""
    web_port: int = DEFAULT_WEB_PORT
    grpc_port: int = DEFAULT_GRPC_PORT


def parse_spec(spec: str) -> RerunSpec:
    """``spawn`` | ``connect[=URL]`` | ``save=FILE.rrd`` | ``serve[=PORT]``; ConfigError otherwise."""
    mode, _, arg = spec.partition("=")
    if mode == "spawn":
        return RerunSpec("spawn")
    if mode == "connect":
        url = arg or DEFAULT_CONNECT_URL
        if "://" not in url:  # host:port shorthand
            url = f"rerun+http://{url}/proxy"
        _host_port(url)
        return RerunSpec("connect", url=url)
    if mode == "save":
        if not arg:
            raise ConfigError("rerun save needs a file: --rerun save=FILE.rrd")
        return RerunSpec("save", path=arg)
    if mode == "serve":
        if not arg:
            return RerunSpec("serve")
        try:
            port = int(arg)
        except ValueError:
            raise ConfigError(f"rerun serve=PORT needs a port number, got {arg!r}") from None
        if not 1 <= port <= 65534:
            raise ConfigError(f"rerun serve port must be 1..65534, got {port}")
        return RerunSpec("serve", web_port=port, grpc_port=port + 1)
    raise ConfigError(f"rerun must be spawn, connect[=URL], save=FILE.rrd or serve[=PORT], got {spec!r}")


def _host_port(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if not u.hostname:
        raise ConfigError(f"rerun connect URL has no host: {url!r}")
    try:
        port = u.port or DEFAULT_GRPC_PORT
    except ValueError:
        raise ConfigError(f"rerun connect URL has a bad port: {url!r}") from None
    return u.hostname, port


def probe_tcp(host: str, port: int, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """True when something accepts a TCP connection at host:port within ``timeout_s``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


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


# -- Allan plot geometry (log-log in a 2D view) -------------------------------------------------
def _loglog(tau_s: npt.NDArray[np.float64], adev_dps: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Points of a log-log plot in a 2D view: x = log10(tau / s), y = -log10(adev / deg/s)
    (the 2D view's y axis points down, so larger deviations are drawn higher)."""
    ok = (tau_s > 0) & (adev_dps > 0) & np.isfinite(adev_dps)
    return np.column_stack([np.log10(tau_s[ok]), -np.log10(adev_dps[ok])])


def _grid(x0: int, x1: int, y0: int, y1: int) -> tuple[list[npt.NDArray[np.float64]], npt.NDArray[np.float64],
                                                         list[str]]:
    """Decade grid lines and their labels for decades x0..x1 (tau) and y0..y1 (adev)."""
    strips: list[npt.NDArray[np.float64]] = []
    pos: list[tuple[float, float]] = []
    labels: list[str] = []
    for d in range(x0, x1 + 1):
        strips.append(np.array([[d, -y1], [d, -y0]], np.float64))
        pos.append((d, -y0 + 0.08))
        labels.append(f"tau 1e{d} s")
    for d in range(y0, y1 + 1):
        strips.append(np.array([[x0, -d], [x1, -d]], np.float64))
        pos.append((x0 - 0.05, -d))
        labels.append(f"1e{d} deg/s")
    return strips, np.array(pos, np.float64), labels


# -- the sink ------------------------------------------------------------------------------------
class RerunSink:
    """The daemon's rerun output.  ``write(out, daemon)`` for every :class:`OutputBlock`,
    ``tick(daemon)`` from the daemon's timers (optional: health is also logged from ``write``),
    ``close()`` at exit.  ``daemon`` is duck-typed: ``pipeline`` (required), and where present
    ``source.counters_dict()``, ``mav_sinks``, ``reconnects``, ``heartbeat_state``, ``input_down``."""

    def __init__(self, rec: rr.RecordingStream, *, live: bool = True, ring_capacity: int = ALLAN_MAX_SAMPLES,
                 worker: bool = True) -> None:
        self.rec = rec
        self._live = live
        self._lock = threading.Lock()
        self._parts: list[tuple[OutputBlock, float]] = []
        self._rows = 0
        self._last_flush = time.monotonic()
        self._next_allan = self._last_flush + 1.0
        self._next_health = self._last_flush
        self._sample_index = 0  # samples seen by the filter decimation (its phase)
        self._comp_ring = RingBuffer(max(64, min(ring_capacity, ALLAN_MAX_SAMPLES)))
        self._model_version = 0
        self._last_t_us = 0
        self._health_prev: tuple[float, int, int] | None = None
        self._events_prev: dict[str, Any] = {}
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gyrod-rerun") if worker else None
        self._job: Future[None] | None = None
        self._styled = False
        self._pipeline: Any = None
        self._grids: dict[str, tuple[int, int, int, int]] = {}
        self._stop = threading.Event()
        self._connector: threading.Thread | None = None
        self.rows_sent = 0
        self.rows_dropped = 0
        self.allan_refreshes = 0
        self.band_updates = 0
        if live:
            self._style()

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: str, cfg: Any = None) -> RerunSink:
        """Open the sink ``spec`` names (see the module docstring); ``cfg`` a DaemonConfig (its
        ``ring_capacity`` sizes the compensated-rate buffer of the Allan plot)."""
        s = parse_spec(spec)
        ring = int(getattr(cfg, "ring_capacity", ALLAN_MAX_SAMPLES))
        rec = rr.RecordingStream("gyrod", recording_id=str(uuid.uuid4()))
        bp = make_blueprint()
        if s.mode == "save":
            try:
                Path(s.path).parent.mkdir(parents=True, exist_ok=True)
                with open(s.path, "wb"):
                    pass
            except OSError as e:
                raise ConfigError(f"cannot write rerun recording {s.path}: {e.strerror}") from None
            rec.save(s.path, default_blueprint=bp, write_footer=False)
            log.info("rerun: recording to %s", s.path)
            return cls(rec, ring_capacity=ring)
        if s.mode == "serve":
            url = rec.serve_grpc(grpc_port=s.grpc_port, default_blueprint=bp, server_memory_limit=SERVE_MEMORY_LIMIT)
            rr.serve_web_viewer(web_port=s.web_port, open_browser=False, connect_to=url)
            err(f"gyrod: rerun web viewer: http://127.0.0.1:{s.web_port}/?url={url}")
            return cls(rec, ring_capacity=ring)
        if s.mode == "spawn":
            rr.spawn(port=DEFAULT_GRPC_PORT, connect=False, memory_limit=SPAWN_MEMORY_LIMIT,
                     server_memory_limit=SERVE_MEMORY_LIMIT, hide_welcome_screen=True)
            s = RerunSpec("connect", url=DEFAULT_CONNECT_URL)
        sink = cls(rec, live=False, ring_capacity=ring)
        sink._start_connector(s.url, bp)
        return sink

    def _start_connector(self, url: str, bp: rrb.Blueprint) -> None:
        host, port = _host_port(url)

        def run() -> None:
            said_absent = False
            while not self._stop.is_set():
                up = probe_tcp(host, port)
                if up and not self._live:
                    self.rec.connect_grpc(url, default_blueprint=bp)
                    with self._lock:
                        self._styled = False
                        self._style()
                        self._live = True
                    log.info("rerun: streaming to the viewer at %s", url)
                    said_absent = False
                elif not up:
                    if self._live:
                        with self._lock:
                            self._live = False
                        self.rec.disconnect()
                    if not said_absent:
                        log.warning("rerun: no viewer at %s; rerun data is dropped until one appears "
                                    "(checked every %.0f s)", url, PROBE_PERIOD_S)
                        said_absent = True
                self._stop.wait(PROBE_PERIOD_S)

        self._connector = threading.Thread(target=run, name="gyrod-rerun-connect", daemon=True)
        self._connector.start()

    def _style(self) -> None:
        if not self._styled:
            log_styling(self.rec)
            self._styled = True

    @property
    def live(self) -> bool:
        """True while data goes to rerun (always, except in connect/spawn mode without a viewer)."""
        return self._live

    # -- the per-block path ------------------------------------------------------------------------
    def write(self, out: OutputBlock, daemon: Any) -> None:
        """Buffer one block (a reference, no copy); send when ``FLUSH_PERIOD_S`` or ``FLUSH_ROWS``
        is reached; start the slower refreshes when they are due."""
        n = len(out)
        if n == 0:
            return
        now = time.monotonic()
        self._parts.append((out, time.time()))
        self._rows += n
        self._last_t_us = int(out.t_us[-1])
        pipeline = self._pipeline = daemon.pipeline
        if pipeline.model_version != self._model_version:
            self._model_version = pipeline.model_version
            self._flush()
            if self._live:
                self._log_model(pipeline, int(out.t_us[0]))
        elif self._rows >= FLUSH_ROWS or now - self._last_flush >= FLUSH_PERIOD_S:
            self._flush()
        if now >= self._next_health:
            self.tick(daemon)
        if now >= self._next_allan:  # retried a second later while there is too little data
            self._next_allan = now + (ALLAN_PERIOD_S if self._refresh_allan(pipeline) else 1.0)

    def tick(self, daemon: Any) -> None:
        """Health counters and state-change events, at most every ``HEALTH_PERIOD_S``."""
        now = time.monotonic()
        if now < self._next_health:
            return
        self._next_health = now + HEALTH_PERIOD_S
        if self._parts and now - self._last_flush >= FLUSH_PERIOD_S:
            self._flush()
        if self._live:
            self._log_health(daemon, now)

    def _flush(self) -> None:
        parts, self._parts, rows, self._rows = self._parts, [], self._rows, 0
        self._last_flush = time.monotonic()
        if not parts:
            return
        if not self._live:
            self.rows_dropped += rows
            return
        blocks = [p for p, _ in parts]
        out = OutputBlock.concat(blocks)
        wall = np.concatenate([w - (p.t_us[-1] - p.t_us) * 1e-6 for p, w in parts])
        self._comp_ring.extend(out.t_us, out.rate_rad_s)
        self._send_gyro(out, wall)
        self._send_filter(out, wall)
        self.rows_sent += rows

    def _times(self, t_us: npt.NDArray[np.int64], wall: npt.NDArray[np.float64]) -> list[rr.TimeColumn]:
        return [rr.TimeColumn(SENSOR_TIMELINE, duration=t_us.astype("timedelta64[us]")),
                rr.TimeColumn(WALL_TIMELINE, timestamp=wall)]

    def _send(self, path: str, times: list[rr.TimeColumn], values: npt.NDArray[np.float64]) -> None:
        self.rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values))

    def _stride(self, rate_hz: float, max_hz: float) -> int:
        return max(1, math.ceil(rate_hz / max_hz - 1e-9)) if rate_hz > 0 else 1

    def _send_gyro(self, out: OutputBlock, wall: npt.NDArray[np.float64]) -> None:
        k = self._stride(self._rate_hz(out), GYRO_MAX_HZ)
        sl = slice(None, None, k)
        times = self._times(out.t_us[sl], wall[sl])
        for a, axis in enumerate(AXES):
            self._send(GYRO_RAW.format(axis=axis), times, out.raw_rad_s[sl, a] * DEG)
            self._send(GYRO_COMP.format(axis=axis), times, out.rate_rad_s[sl, a] * DEG)

    def _rate_hz(self, out: OutputBlock) -> float:
        if len(out) < 2:
            return 0.0
        span = float(out.t_us[-1] - out.t_us[0])
        return (len(out) - 1) * 1e6 / span if span > 0 else 0.0

    def _send_filter(self, out: OutputBlock, wall: npt.NDArray[np.float64]) -> None:
        n = len(out)
        k = self._stride(self._rate_hz(out), FILTER_MAX_HZ)
        first = (-self._sample_index) % k
        self._sample_index += n
        idx = np.arange(first, n, k)
        if idx.size == 0:
            return
        times = self._times(out.t_us[idx], wall[idx])
        for a, axis in enumerate(AXES):
            ax = out.axes[a]
            sigma3 = 3.0 * np.sqrt(ax.innovation_var[idx]) * DEG
            self._send(FILTER_ALPHA.format(axis=axis), times, ax.alpha[idx])
            self._send(FILTER_INNOV.format(axis=axis), times, ax.innovation_rad_s[idx] * DEG)
            self._send(FILTER_INNOV_HI.format(axis=axis), times, sigma3)
            self._send(FILTER_INNOV_LO.format(axis=axis), times, -sigma3)
            self._send(FILTER_BIAS.format(axis=axis), times, ax.bias_rad_s[idx] * DEG)
            self._send(FILTER_MOVING.format(axis=axis), times, ax.moving[idx].astype(np.float64))

    def _send_r(self, pipeline: Any, t_us: int) -> None:
        for a, m in enumerate(pipeline.methods):
            r = getattr(m, "r_current", None)
            if isinstance(r, float) and math.isfinite(r):
                self._scalar(FILTER_R.format(axis=AXES[a]), t_us, r * DEG * DEG)

    def _scalar(self, path: str, t_us: int, value: float) -> None:
        times = self._times(np.array([t_us], np.int64), np.array([time.time()]))
        self._send(path, times, np.array([value], np.float64))

    # -- model and bands ----------------------------------------------------------------------------
    def _log_model(self, pipeline: Any, t_first_us: int) -> None:
        """At a model_version change: AR(2) coefficients, residual variances, R, mean; events;
        the band reconstructions of the identification window (worker thread)."""
        version = pipeline.model_version
        names = []
        for a, m in enumerate(pipeline.methods):
            axis = AXES[a]
            model = getattr(m, "model", None)
            bands = getattr(model, "bands", None)
            if model is None or not bands:
                continue
            names.append(axis)
            for b in bands:
                if b.name not in BAND_NAMES:
                    continue
                for p, v in (("a1", b.a1), ("a2", b.a2), ("q", b.q * DEG * DEG)):
                    self._scalar(MODEL_PARAM.format(axis=axis, band=b.name, param=p), t_first_us, float(v))
            self._scalar(MODEL_R.format(axis=axis), t_first_us, float(model.R) * DEG * DEG)
            self._scalar(MODEL_MEAN.format(axis=axis), t_first_us, float(model.mean) * DEG)
        self._send_r(pipeline, t_first_us)
        what = f"AR(2) models logged for {', '.join(names)}" if names else "the method exposes no AR(2) model"
        self._event(f"model v{version} in force at sensor t = {t_first_us / 1e6:.3f} s ({what})", t_first_us)
        if pipeline.last_window is not None:
            t, w = pipeline.last_window
            self._submit(lambda: self._log_bands(t, w))

    def _log_bands(self, t_us: npt.NDArray[np.int64], w: npt.NDArray[np.float64]) -> None:
        for a, axis in enumerate(AXES):
            ok = np.isfinite(w[:, a])
            x, tx = w[ok, a], t_us[ok]
            if x.size < MIN_WINDOW:
                continue
            rec = decompose(x - x.mean())
            for b in BAND_NAMES:
                tt, vv = envelope(tx, rec[b] * DEG, BAND_POINTS)
                wall = np.asarray(time.time() - (self._last_t_us - tt) * 1e-6, np.float64)
                self._send(BANDS.format(axis=axis, band=b), self._times(tt, wall), vv)
        self.band_updates += 1

    # -- Allan deviation ----------------------------------------------------------------------------
    def _refresh_allan(self, pipeline: Any, wait: bool = False) -> bool:
        """Start (or with ``wait`` run) an Allan refresh; False when there is too little data."""
        rate_hz = float(pipeline.rate_hz)
        if not self._live or rate_hz <= 0 or len(self._comp_ring) < ALLAN_MIN_SAMPLES:
            return False
        _, raw = pipeline.ring.latest(ALLAN_MAX_SAMPLES)
        _, comp = self._comp_ring.latest(ALLAN_MAX_SAMPLES)
        t_us = self._last_t_us
        if wait:
            self._log_allan(raw, comp, rate_hz, t_us)
        else:
            self._submit(lambda: self._log_allan(raw, comp, rate_hz, t_us))
        return True

    def _log_allan(self, raw: npt.NDArray[np.float64], comp: npt.NDArray[np.float64], rate_hz: float,
                   t_us: int) -> None:
        times = self._times(np.array([t_us], np.int64), np.array([time.time()]))
        self.rec.set_time(SENSOR_TIMELINE, duration=t_us * 1e-6)  # for rec.log (time context of this thread)
        self.rec.set_time(WALL_TIMELINE, timestamp=time.time())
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
            rec = self.rec
            if self._grids.get(axis) != (x0, x1, y0, y1):  # the decade grid only when its range changes
                self._grids[axis] = (x0, x1, y0, y1)
                strips, lpos, labels = _grid(x0, x1, y0, y1)
                rec.log(ALLAN_GRID.format(axis=axis), rr.LineStrips2D(strips, colors=(70, 70, 70),
                                                                      radii=rr.Radius.ui_points(0.5)))
                rec.log(ALLAN_GRID_LABELS.format(axis=axis),
                        rr.Points2D(lpos, labels=labels, radii=rr.Radius.ui_points(0.1), colors=(140, 140, 140)))
            for path, pts_c, name, colour in ((ALLAN_RAW, rr_raw, "raw", RAW_GREY),
                                              (ALLAN_COMP, rr_comp, "compensated", COLOURS[axis])):
                label = name
                if name in fits:
                    f = fits[name]
                    label += f": N={f.term('N').conventional:.3g} B={f.term('B').conventional:.3g}"
                rec.log(path.format(axis=axis), rr.LineStrips2D([pts_c], colors=colour, labels=label,
                                                                radii=rr.Radius.ui_points(1.5)))
            if "compensated" in fits:
                ad = curves["compensated"]
                tau = np.logspace(math.log10(ad.tau_s[0]), math.log10(ad.tau_s[-1]), 50)
                rec.log(ALLAN_FIT.format(axis=axis), rr.LineStrips2D(
                    [_loglog(tau, fits["compensated"].model_adev(tau))], colors=(240, 200, 60),
                    labels="fit (compensated)", radii=rr.Radius.ui_points(0.8)))
                f = fits["compensated"]
                for sym, term in (("N", "N_deg_rt_h"), ("B", "B_deg_h"), ("K", "K_deg_h15")):
                    self._send(ALLAN_TERM.format(axis=axis, term=term), times,
                               np.array([f.term(sym).conventional], np.float64))
            rec.log(ALLAN_TERMS.format(axis=axis), rr.TextDocument("\n".join(text), media_type="text/markdown"))
        self.allan_refreshes += 1

    # -- health -----------------------------------------------------------------------------------
    def _log_health(self, daemon: Any, now: float) -> None:
        pipeline = daemon.pipeline
        c = pipeline.counters
        src: dict[str, int] = {}
        source = getattr(daemon, "source", None)
        if source is not None and hasattr(source, "counters_dict"):
            src = source.counters_dict()
        mav = list(getattr(daemon, "mav_sinks", []))
        rates = (0.0, 0.0)
        if self._health_prev is not None:
            t0, n_in0, n_out0 = self._health_prev
            dt = max(now - t0, 1e-6)
            rates = ((c.samples_in - n_in0) / dt, (c.samples_out - n_out0) / dt)
        self._health_prev = (now, c.samples_in, c.samples_out)
        values = {
            "input_rate_hz": rates[0], "output_rate_hz": rates[1],
            "crc_errors": src.get("crc_errors", 0) + src.get("checksum_errors", 0) + src.get("bad_data", 0),
            "resyncs": src.get("resyncs", 0), "gaps": c.gaps, "samples_missing": c.samples_missing,
            "saturated": c.saturated, "dropped": c.not_finite + c.out_of_order + c.duplicates,
            "reconnects": getattr(daemon, "reconnects", 0),
            "mav_sent": sum(getattr(m.counters, "sent", 0) for m in mav),
            "mav_dropped": sum(getattr(m.counters, "dropped", 0) for m in mav),
            "rerun_rows_dropped": self.rows_dropped,
        }
        t_us = self._last_t_us
        times = self._times(np.array([t_us], np.int64), np.array([time.time()]))
        for name, v in values.items():
            self._send(HEALTH.format(name=name), times, np.array([float(v)]))
        self._send_r(pipeline, t_us)
        state = {"pipeline": getattr(pipeline.state, "value", str(pipeline.state)),
                 "heartbeat": getattr(getattr(daemon, "heartbeat_state", None), "name", None),
                 "input": "lost" if getattr(daemon, "input_down", False) else "up",
                 "rewarmups": c.rewarmups, "time_resets": c.time_resets,
                 "refits_skipped_motion": c.refits_skipped_motion}
        for k, v in state.items():
            if v is not None and self._events_prev.get(k) != v:
                if k in self._events_prev:
                    self._event(f"{k}: {self._events_prev[k]} -> {v}", t_us)
                else:
                    self._event(f"{k}: {v}", t_us)
                self._events_prev[k] = v

    def _event(self, text: str, t_us: int) -> None:
        if not self._live:
            return
        self.rec.send_columns(HEALTH_EVENTS, indexes=self._times(np.array([t_us], np.int64), np.array([time.time()])),
                              columns=rr.TextLog.columns(text=[text], level=["INFO"]))

    # -- worker and close -------------------------------------------------------------------------
    def _submit(self, job: Callable[[], None]) -> None:
        if self._executor is None:
            job()
            return
        if self._job is not None and not self._job.done():
            return  # the previous refresh is still running: skip this one (bounded work)
        self._job = self._executor.submit(job)

    def close(self) -> None:
        """Send what is buffered, finish the running refresh, log a last Allan refresh, flush
        and disconnect."""
        self._stop.set()
        if self._connector is not None:
            self._connector.join(timeout=2.0)
        self._flush()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            job, self._job = self._job, None
            if job is not None and job.done() and not job.cancelled() and job.exception() is not None:
                log.warning("rerun: the last refresh failed: %s", job.exception())
        if self._pipeline is not None:
            self._refresh_allan(self._pipeline, wait=True)  # the recording ends with the final curve
        if self._live:
            try:
                self.rec.flush(timeout_sec=2.0)
            except RuntimeError as e:  # rerun raises when a viewer went away mid-flush
                log.warning("rerun: flush at exit: %s", e)
        self.rec.disconnect()
        if self.rows_dropped:
            log.warning("rerun: %d samples were not sent (no viewer)", self.rows_dropped)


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


# -- benchmark --------------------------------------------------------------------------------------
@dataclass
class _BenchHost:
    """The part of a Daemon a RerunSink reads (for ``bench_rerun``)."""

    pipeline: Any
    reconnects: int = 0
    input_down: bool = False
    mav_sinks: tuple[()] = ()


def bench_rerun(rate_hz: float = 1000.0, seconds: float = 60.0, block: int = 10) -> dict[str, float]:
    """CPU per sample (process time, rerun's own threads included) of the rerun sink at
    ``rate_hz`` with 3 axes, against the same pipeline without rerun in the same run.

    The pipeline is fed blocks of ``block`` samples (what a 1 kHz sensor gives at a 100 Hz
    wake-up rate), into a ``save`` recording in a temporary directory.  The Allan refresh runs
    on wall-clock time, which a benchmark compresses, so its cost is measured on its own and
    amortised over ``ALLAN_PERIOD_S`` of samples at ``rate_hz``; the band reconstruction is
    amortised over one identification per ``refit_s`` (600 s).
    """
    from gyrod.lab.simulate import simulate_adxrs300  # noqa: PLC0415
    from gyrod.pipeline import Pipeline, PipelineSettings  # noqa: PLC0415

    warm_s = 10.0
    data = simulate_adxrs300(duration_s=warm_s + seconds, rate_hz=rate_hz, seed=7)
    n = len(data)
    cut = int(warm_s * rate_hz)
    blocks = [data.slice(i, min(i + block, n)) for i in range(cut, n, block)]

    def fresh() -> Pipeline:
        p = Pipeline(PipelineSettings(method="ms-fakf", warmup_s=warm_s - 0.5, refit_s=1e9,
                                      refit_in_thread=False))
        p.process(data.slice(0, cut))
        return p

    def run(sink: RerunSink | None) -> float:
        p = fresh()
        host = _BenchHost(p)
        if sink is not None:
            sink._model_version = p.model_version  # bands are costed separately below
        t0 = time.process_time()
        for b in blocks:
            o = p.process(b)
            if sink is not None and o is not None:
                sink.write(o, host)
        if sink is not None:
            sink._flush()
            sink.rec.flush()
        dt = time.process_time() - t0
        p.close()
        return dt / (n - cut)

    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        run(None)  # compile / warm caches
        base, with_rr = [], []
        sinks = []
        for i in range(3):
            base.append(run(None))
            sink = RerunSink.from_spec(f"save={tmp}/bench{i}.rrd")
            sink._next_allan = math.inf  # Allan costed on its own below
            with_rr.append(run(sink))
            sinks.append(sink)
        # Allan refresh, one run, synchronous
        s = sinks[-1]
        p = fresh()
        for b in blocks[: int(ALLAN_MAX_SAMPLES / block)]:
            o = p.process(b)
            if o is not None:
                s._comp_ring.extend(o.t_us, o.rate_rad_s)
        allan, bands = [], []
        for _ in range(4):  # the first of each warms imports and caches
            t0 = time.process_time()
            _, raw = p.ring.latest(ALLAN_MAX_SAMPLES)
            _, comp = s._comp_ring.latest(ALLAN_MAX_SAMPLES)
            s._log_allan(raw, comp, p.rate_hz, s._last_t_us)
            s.rec.flush()
            allan.append(time.process_time() - t0)
            t_w, w = p.ring.latest()
            t0 = time.process_time()
            s._log_bands(t_w, w)
            s.rec.flush()
            bands.append(time.process_time() - t0)
        allan_s, bands_s = float(np.median(allan[1:])), float(np.median(bands[1:]))
        for sk in sinks:
            sk.close()
        p.close()
        dead = _dead_port_cost(blocks, fresh, n - cut)
    res["base_us_per_sample"] = min(base) * 1e6
    res["with_rerun_us_per_sample"] = min(with_rr) * 1e6
    res["stream_us_per_sample"] = (min(with_rr) - min(base)) * 1e6
    res["allan_refresh_ms"] = allan_s * 1e3
    res["allan_us_per_sample"] = allan_s / (ALLAN_PERIOD_S * rate_hz) * 1e6
    res["bands_ms"] = bands_s * 1e3
    res["bands_us_per_sample"] = bands_s / (600.0 * rate_hz) * 1e6
    res["rerun_us_per_sample"] = res["stream_us_per_sample"] + res["allan_us_per_sample"] + res["bands_us_per_sample"]
    res["dead_viewer_us_per_sample"] = dead
    res["target_us_per_sample"] = 10.0
    return res


def _dead_port_cost(blocks: list[Any], fresh: Callable[[], Any], n: int) -> float:
    """Extra CPU per sample of ``connect`` to a port where nothing listens."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = fresh()
    host = _BenchHost(p)
    t0 = time.process_time()
    for b in blocks:
        p.process(b)
    base = time.process_time() - t0
    p.close()
    logging.getLogger("gyrod.rerun").disabled = True
    try:
        sink = RerunSink.from_spec(f"connect=127.0.0.1:{port}")
        p = fresh()
        host = _BenchHost(p)
        t0 = time.process_time()
        for b in blocks:
            o = p.process(b)
            if o is not None:
                sink.write(o, host)
        dead = time.process_time() - t0
        sink.close()
        p.close()
    finally:
        logging.getLogger("gyrod.rerun").disabled = False
    return (dead - base) / n * 1e6
