"""Live diagnostics in rerun (``--rerun``): the daemon's sink for a viewer a gyro engineer keeps open.

Modes (``cfg.rerun``, parsed by :mod:`gyrod.rerun_spec`: ``KIND:TARGET`` as for ``--out``):

* ``spawn``: start the native viewer (``rerun``) with ``SPAWN_MEMORY_LIMIT`` and stream to it.
* ``connect[:URL]``: stream to a viewer that is already running (default
  ``rerun+http://127.0.0.1:9876/proxy``).  The viewer's TCP port is probed on a background
  thread (``PROBE_TIMEOUT_S``, every ``PROBE_PERIOD_S``); nothing is handed to rerun while it
  is absent (the SDK would block ~5 s and then buffer without bound), the daemon says so once,
  counts the rows it dropped, and starts streaming when a viewer appears.
* ``save:FILE.rrd``: write a recording (no footer, so memory stays bounded; a killed daemon
  leaves a readable file).
* ``serve[:PORT]``: a gRPC server plus the web viewer (web viewer on PORT, default 9090; gRPC
  on PORT + 1, default 9876 when PORT is not given), the URL to open printed.  The SDK's own
  ``serve_grpc`` / ``serve_web_viewer`` (rerun 0.46) bind every interface with no option to
  narrow it, so the server is the rerun CLI's (``rerun --serve-web --bind ADDR``) in a child
  process bound to ``cfg.rerun_bind`` (default 127.0.0.1: nothing beyond loopback; any other
  address is said with a warning, the server has no authentication), and the sink streams to
  it as in ``connect``; the child is stopped at close.  The server keeps at most
  ``SERVE_MEMORY_LIMIT`` for late viewers.

What is logged, and the decimation, are documented with the entity paths in ``docs/rerun.md``;
the path constants of :mod:`gyrod.outputs.rerun_layout` are that interface.  This module holds
the sink: the ``--rerun`` spec, the viewer connection and the per-sample logging.  Cost:
:meth:`RerunSink.write` only keeps a reference to the block; every ``FLUSH_PERIOD_S`` (or
``FLUSH_ROWS``) the buffered blocks are concatenated and sent with one ``send_columns`` per
entity.  The Allan deviation and the band reconstructions (:mod:`gyrod.outputs.rerun_analysis`)
run on one worker thread (a refresh is skipped while the previous one runs).
:func:`gyrod.lab.rerun_bench.bench_rerun` measures the CPU per sample against the same pipeline
without rerun.

Size (~510 lines, the layout and the analysis worker already split off): what is left is one
class whose per-block path, viewer connection and health logging share one buffer and lock,
plus the ``--rerun`` spec it is built from.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import socket
import subprocess
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from gyrod.console import err
from gyrod.errors import ConfigError, DeviceError

# imported here, not on the worker at the first refresh: rerun_analysis pulls in gyrod.analysis.allan
# (scipy.optimize), which must be paid at start-up, not mid-run
from gyrod.outputs.rerun_analysis import ALLAN_MIN_SAMPLES, AllanPlot, log_bands
from gyrod.outputs.rerun_layout import (
    AXES,
    BAND_NAMES,
    DEG,
    FILTER_ALPHA,
    FILTER_BIAS,
    FILTER_INNOV,
    FILTER_INNOV_HI,
    FILTER_INNOV_LO,
    FILTER_MOVING,
    FILTER_R,
    GYRO_COMP,
    GYRO_RAW,
    HEALTH,
    HEALTH_EVENTS,
    MODEL_MEAN,
    MODEL_PARAM,
    MODEL_R,
    log_styling,
    make_blueprint,
    send_scalars,
    time_columns,
)
from gyrod.pipeline import Notice, OutputBlock, Severity
from gyrod.rerun_spec import (  # noqa: F401 (parse_spec: the sink's spec parser, re-exported)
    DEFAULT_CONNECT_URL,
    DEFAULT_GRPC_PORT,
    LOOPBACK_BINDS,
    RerunSpec,
    host_port,
    parse_spec,
)
from gyrod.ring import RingBuffer

log = logging.getLogger("gyrod.rerun")


# -- bounds and periods ---------------------------------------------------------------------
FLUSH_PERIOD_S = 0.1  #: wall time between two sends of the buffered blocks
FLUSH_ROWS = 8192  #: ... or as soon as this many samples are buffered
GYRO_MAX_HZ = 1000.0  #: gyro/{axis}/raw|compensated: every sample up to this rate, decimated above
FILTER_MAX_HZ = 100.0  #: filter/...: every k-th sample, k = ceil(rate / FILTER_MAX_HZ)
ALLAN_PERIOD_S = 10.0  #: wall time between two Allan refreshes (~20 ms CPU each: 2 us/sample at 1 kHz)
ALLAN_MAX_SAMPLES = 65_536  #: newest samples used (fixed-size buffer of compensated rates)
HEALTH_PERIOD_S = 1.0  #: wall time between two health/... rows
SPAWN_MEMORY_LIMIT = "1GB"  #: native viewer: drops the oldest data beyond this
SERVE_MEMORY_LIMIT = "512MiB"  #: gRPC server: buffer kept for late viewers
PROBE_TIMEOUT_S = 0.3
PROBE_PERIOD_S = 5.0


SERVER_START_S = 15.0  #: serve: longest wait for the rerun CLI's gRPC port to accept


def rerun_binary() -> str:
    """The rerun CLI binary rerun-sdk ships (``$RERUN_CLI_PATH`` first, as ``python -m rerun_cli``
    does).  Run directly, not through that wrapper: stopping the wrapper would leave the server
    running.  ConfigError when it is not there."""
    path = os.environ.get("RERUN_CLI_PATH")
    if not path:
        spec = importlib.util.find_spec("rerun_cli")
        if spec is None or spec.origin is None:
            raise ConfigError("rerun serve needs the rerun CLI of rerun-sdk: pip install 'gyrod[viewer]'")
        path = str(Path(spec.origin).parent / "rerun")
    if not os.access(path, os.X_OK):
        raise ConfigError(f"rerun serve needs the rerun CLI binary, not found at {path}")
    return path


def server_command(s: RerunSpec, bind: str) -> list[str]:
    """The rerun CLI command of serve mode: gRPC server and web viewer bound to ``bind``."""
    return [rerun_binary(), "--serve-web", "--bind", bind, "--port", str(s.grpc_port),
            "--web-viewer-port", str(s.web_port), "--server-memory-limit", SERVE_MEMORY_LIMIT]


def start_server(s: RerunSpec, bind: str) -> subprocess.Popen[bytes]:
    """Start serve mode's server (:func:`server_command`) and wait until its gRPC port accepts;
    DeviceError with the CLI's last output when it does not within ``SERVER_START_S``."""
    if bind not in LOOPBACK_BINDS:
        log.warning("rerun serve listens on %s: anyone who can reach this host on ports %d and %d sees the "
                    "diagnostics (no authentication)", bind, s.web_port, s.grpc_port)
    with tempfile.TemporaryFile() as log_file:  # the CLI's own log: read back only when it fails
        proc = subprocess.Popen(server_command(s, bind), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=log_file, env={**os.environ, "CI": "true"})
        probe = "127.0.0.1" if bind in (*LOOPBACK_BINDS, "0.0.0.0", "::") else bind
        deadline = time.monotonic() + SERVER_START_S
        while time.monotonic() < deadline and proc.poll() is None:
            if probe_tcp(probe, s.grpc_port):
                return proc
            time.sleep(0.1)
        stop_server(proc)
        log_file.seek(0)
        tail = log_file.read().decode("utf-8", "replace").strip().splitlines()
    why = tail[-1] if tail else f"its gRPC port {s.grpc_port} did not open within {SERVER_START_S:g} s"
    raise DeviceError(f"rerun serve: the server did not start ({why}); is port {s.grpc_port} or {s.web_port} "
                      "in use? pick others with --rerun serve:PORT")


def stop_server(proc: subprocess.Popen[bytes]) -> None:
    """Stop serve mode's server (terminate, then kill after 3 s)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=3.0)


def probe_tcp(host: str, port: int, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """True when something accepts a TCP connection at host:port within ``timeout_s``."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False






def _axes_of(pipeline: Any) -> tuple[int, ...]:
    """The axes a pipeline filters (its methods are for these, in order)."""
    return tuple(getattr(pipeline, "axes", None) or (0, 1, 2))


# -- the sink ------------------------------------------------------------------------------------
class RerunSink:
    """The daemon's rerun output.  ``write(out, daemon)`` for every :class:`OutputBlock`,
    ``tick(daemon)`` from the daemon's timers (optional: health is also logged from ``write``),
    ``log_notices(notices)`` for the pipeline's notices, ``close()`` at exit.  ``daemon`` is
    duck-typed: ``pipeline`` (required), and where present ``source.counters_dict()``,
    ``mav_sinks``, ``reconnects``, ``heartbeat_state``, ``input_down``."""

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
        self._allan_plot = AllanPlot()
        self._stop = threading.Event()
        self._connector: threading.Thread | None = None
        self._server: subprocess.Popen[bytes] | None = None  # serve mode's rerun CLI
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
        if s.notice:
            log.warning("%s", s.notice)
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
            bind = str(getattr(cfg, "rerun_bind", LOOPBACK_BINDS[0]))
            server = start_server(s, bind)
            url = f"rerun+http://127.0.0.1:{s.grpc_port}/proxy"
            where = "127.0.0.1" if bind in LOOPBACK_BINDS else bind
            err(f"gyrod: rerun web viewer: http://{where}:{s.web_port}/?url={quote(url, safe='')}")
            sink = cls(rec, live=False, ring_capacity=ring)
            sink._server = server
            sink._start_connector(url, bp)
            return sink
        if s.mode == "spawn":
            rr.spawn(port=DEFAULT_GRPC_PORT, connect=False, memory_limit=SPAWN_MEMORY_LIMIT,
                     server_memory_limit=SERVE_MEMORY_LIMIT, hide_welcome_screen=True)
            s = RerunSpec("connect", url=DEFAULT_CONNECT_URL)
        sink = cls(rec, live=False, ring_capacity=ring)
        sink._start_connector(s.url, bp)
        return sink

    def _start_connector(self, url: str, bp: rrb.Blueprint) -> None:
        host, port = host_port(url)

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
        return time_columns(t_us, wall)

    def _send(self, path: str, times: list[rr.TimeColumn], values: npt.NDArray[np.float64]) -> None:
        send_scalars(self.rec, path, times, values)

    def _stride(self, rate_hz: float, max_hz: float) -> int:
        return max(1, math.ceil(rate_hz / max_hz - 1e-9)) if rate_hz > 0 else 1

    def _send_gyro(self, out: OutputBlock, wall: npt.NDArray[np.float64]) -> None:
        k = self._stride(self._rate_hz(out), GYRO_MAX_HZ)
        sl = slice(None, None, k)
        times = self._times(out.t_us[sl], wall[sl])
        for a in out.present:  # only the axes the input measures
            axis = AXES[a]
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
            if ax is None:  # an axis the input does not measure
                continue
            sigma3 = 3.0 * np.sqrt(ax.innovation_var[idx]) * DEG
            self._send(FILTER_ALPHA.format(axis=axis), times, ax.alpha[idx])
            self._send(FILTER_INNOV.format(axis=axis), times, ax.innovation_rad_s[idx] * DEG)
            self._send(FILTER_INNOV_HI.format(axis=axis), times, sigma3)
            self._send(FILTER_INNOV_LO.format(axis=axis), times, -sigma3)
            self._send(FILTER_BIAS.format(axis=axis), times, ax.bias_rad_s[idx] * DEG)
            self._send(FILTER_MOVING.format(axis=axis), times, ax.moving[idx].astype(np.float64))

    def _send_r(self, pipeline: Any, t_us: int) -> None:
        for a, m in zip(_axes_of(pipeline), pipeline.methods, strict=False):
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
        for a, m in zip(_axes_of(pipeline), pipeline.methods, strict=False):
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
        log_bands(self.rec, t_us, w, lambda: self._last_t_us)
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
        self._allan_plot.log(self.rec, raw, comp, rate_hz, t_us)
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
        state = {"pipeline": pipeline.state.value,
                 "heartbeat": getattr(getattr(daemon, "heartbeat_state", None), "name", None),
                 "input": "lost" if getattr(daemon, "input_down", False) else "up",
                 "rewarmups": c.rewarmups, "time_resets": c.time_resets,
                 "refits_skipped_motion": c.refits_skipped_motion,
                 # the warm-up guard: motion seen, where the model came from, why it cannot complete
                 "warmup_motion": c.warmup_motion, "model_source": pipeline.model_source.value,
                 "warmup": pipeline.warmup_reason,  # None (nothing to say) is not logged
                 "restarts_after_gap": c.restarts_after_gap}
        for k, v in state.items():
            if v is not None and self._events_prev.get(k) != v:
                if k in self._events_prev:
                    self._event(f"{k}: {self._events_prev[k]} -> {v}", t_us)
                else:
                    self._event(f"{k}: {v}", t_us)
                self._events_prev[k] = v

    def log_notices(self, notices: list[Notice]) -> None:
        """The pipeline's notices for the operator (motion in the warm-up, a warm-up that
        cannot complete, a saved state loaded, ignored or replaced, ...) as events at their
        sensor time: level WARN for warnings, INFO otherwise."""
        for n in notices:
            self._event(n.text, n.t_us, "WARN" if n.severity is Severity.WARNING else "INFO")

    def _event(self, text: str, t_us: int, level: str = "INFO") -> None:
        if not self._live:
            return
        self.rec.send_columns(HEALTH_EVENTS, indexes=self._times(np.array([t_us], np.int64), np.array([time.time()])),
                              columns=rr.TextLog.columns(text=[text], level=[level]))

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
        if self._server is not None:
            stop_server(self._server)
            self._server = None
        if self.rows_dropped:
            log.warning("rerun: %d samples were not sent (no viewer)", self.rows_dropped)






