"""The daemon: config -> validate -> endpoints -> loop, wired in one readable place.

The loop reads whatever the input has at each wake-up as one block, records it, runs the
pipeline, hands the result to every sink, and keeps the 1 Hz heartbeat, the <= 10 Hz
diagnostics and the status line going on wall-clock timers.  The only broad ``except``
of the code base is here, in :meth:`Daemon.run`, the supervisor: an unexpected error is
logged with the component it came from and, where that is safe, the loop carries on.

Heartbeat ``system_status``: BOOT during warm-up (also one that cannot complete), ACTIVE
while filtering (with a model from a saved state too), CRITICAL when no sample has arrived
for over ``STALL_S`` (or the input is being reconnected).  HIGHRES_IMU goes out in every
state: in BOOT the samples are unmodelled (measured minus the best bias known, flagged
``UNMODELLED``), and NAMED_VALUE_FLOAT ``out_mode`` says which (0 filtered, 1 saved model,
2 unmodelled; :class:`gyrod.pipeline.OutputMode`); the summary gives the share of samples
output in each mode (``modes``).

Axes: the pipeline filters the gyro axes the input measures (``axes`` restricts them: a log's
columns, the sampler board's fitted channels, xyz for MAVLink).  Each source says which
(``Source.axes``: a log and MAVLink when opened, the board with its first frame); the loop hands
them to the pipeline once, before the first block, and to the recorder; the status line and the
summary name them.

Size (~640 lines; the rows path of the compiled hot path added ~100), one module: the two
sources (:class:`ReplaySource`, :class:`DriverSource`) are
the loop's side of each input (opening, axes, reconnect) and share its error policy; the seam to
split along is those sources into a module of their own.

The pipeline's notices (motion in the warm-up, a warm-up that cannot complete, a saved state
ignored or replaced) go out as STATUSTEXT on every MAVLink output and into rerun's event log.  With ``state_file`` the
pipeline's state is read at start (:mod:`gyrod.state_file`) and written after each
identification or refit and at exit.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Protocol, TypeVar

from gyrod.config import FIELDS, DaemonConfig
from gyrod.console import StatusLine
from gyrod.errors import EXIT_INTERNAL, EXIT_OK, DeviceError, GyrodError, InputError
from gyrod.estimators.methods import prepare
from gyrod.pipeline import ModelSource, OutputBlock, OutputMode, Pipeline, PipelineSettings, PipelineState
from gyrod.samples import ALL_AXES, SampleBlock, SampleFlag, axes_name, parse_axes
from gyrod.state_file import read_state, write_state

if TYPE_CHECKING:  # imported where a file sink is opened: pyarrow only when a CSV is written
    from gyrod.outputs.files import CsvSink, Recorder, TlogRecorder
    from gyrod.outputs.mcap_sink import McapSink

log = logging.getLogger("gyrod")
T = TypeVar("T")

STALL_S = 1.0
HEARTBEAT_PERIOD_S = 1.0
DIAG_PERIOD_S = 0.1
STATUS_PERIOD_S = 0.25
RECONNECT_MAX_S = 1.0
READ_TIMEOUT_S = 0.05  #: longest wait for input per iteration (the timers run between)
#: the rows path runs notices, the state file and the timers at least this often (and when a
#: timer is due: the diagnostics' 10 Hz sets the pace)
ROWS_SLOW_PERIOD_S = 0.1
#: consecutive unexpected errors after which the supervisor gives up
MAX_CONSECUTIVE_ERRORS = 20
#: NAMED_VALUE_FLOAT ``out_mode`` per output mode
OUT_MODE_VALUE = {OutputMode.FILTERED: 0.0, OutputMode.SAVED_MODEL: 1.0, OutputMode.UNMODELLED: 2.0}


class Source(Protocol):
    """An input: ``read_block`` returns what arrived (maybe empty); raises the driver's
    ``DeviceLost`` when the device goes away; ``finished`` is True at the end of a replay.
    ``axes``: the gyro axes it measures (ascending indices), None until it knows (a sampler
    board tells with its first frame); known whenever ``read_block`` returns samples."""

    finished: bool

    @property
    def axes(self) -> tuple[int, ...] | None: ...

    def check(self) -> None: ...
    def open(self) -> None: ...
    def read_block(self, timeout_s: float) -> SampleBlock: ...
    def close(self) -> None: ...
    def counters_dict(self) -> dict[str, int]: ...


class CompiledPath(Protocol):
    """The compiled path of a run (:class:`gyrod.compiled_path.rows_host.RowsStep`), chosen once when
    the endpoints open: the input's decoder, the pipeline's steady state and the MAVLink
    output's encoder in one compiled loop.  :meth:`serve` runs the wake-ups until a deadline
    (``time.monotonic_ns``) and returns the rows sent, or -n: the last wake-up's n rows need the
    block path (:meth:`rows_block`); it raises the driver's ``DeviceLost``."""

    def ready(self) -> bool: ...
    def serve(self, deadline_ns: int) -> int: ...
    def rows_block(self, n: int) -> SampleBlock: ...
    def duties(self, now: float) -> None: ...
    def last_diagnostics(self) -> tuple[int, dict[int, tuple[float, float, float]]] | None: ...
    def forget_last(self) -> None: ...


class ReplaySource:
    """A recorded log through the pacing wrapper (``gyrod.replay``); ``want_axes`` the axes to
    use (None: every axis the log has)."""

    def __init__(self, path: str, speed: float | None, loop: bool, want_axes: tuple[int, ...] | None = None,
                 topic: str = "", bag_time: str = "header", message: str | None = None, instance: int = 0) -> None:
        self.path, self.speed, self.loop = path, speed, loop
        self.message, self.instance = message, instance
        self.want_axes = want_axes
        self.topic, self.bag_time = topic or None, bag_time
        self.finished = False
        self._it: Iterator[SampleBlock] | None = None
        self._first: Iterator[SampleBlock] | None = None
        self.axes: tuple[int, ...] | None = None
        self.blocks = 0

    @property
    def _block_size(self) -> int:
        return 4096 if self.speed is None else 256

    def _open_log(self) -> Any:
        from gyrod.replay import BagTime, LogSelect, open_log  # noqa: PLC0415

        try:
            bag_time = BagTime(self.bag_time)
        except ValueError:
            raise InputError("bag_time", f"must be header or receive, not {self.bag_time!r}") from None
        return open_log(self.path, block_size=self._block_size,
                        select=LogSelect(message=self.message, instance=self.instance, axes=self.want_axes,
                                         topic=self.topic, bag_time=bag_time))

    def check(self) -> None:
        """InputError for a log that is missing, no log, or lacks an axis asked for, before
        anything else is opened (the log is opened here; :meth:`open` plays it)."""
        if not Path(self.path).exists():  # a file, or a ROS 2 bag directory
            raise InputError(self.path, "no such file")
        blocks = self._open_log()
        self._first, self.axes = blocks, tuple(blocks.axes)

    def open(self) -> None:
        from gyrod.replay import paced  # noqa: PLC0415

        if self._first is None:
            self.check()

        def blocks() -> Iterator[SampleBlock]:
            first, self._first = self._first, None
            return first if first is not None else self._open_log()

        self._it = iter(paced(blocks, self.speed, loop=self.loop))

    def read_block(self, timeout_s: float) -> SampleBlock:
        assert self._it is not None
        try:
            block = next(self._it)
        except StopIteration:
            self.finished = True
            return SampleBlock.empty()
        self.blocks += 1
        return block

    def close(self) -> None:
        self._it = None

    def counters_dict(self) -> dict[str, int]:
        return {"blocks": self.blocks}


class DriverSource:
    """A live driver (serial or MAVLink) that has ``open``/``read_block``/``close``/``counters``.
    ``device``: a device node that must exist at start-up (serial); ``request_hz``: ask the
    sender for the IMU message at that rate after every (re)open (MAVLink)."""

    def __init__(self, driver: Any, device: str | None = None, request_hz: float = 0.0) -> None:
        self.driver = driver
        self.device = device
        self.request_hz = request_hz
        self.finished = False

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The driver's ``axes`` (the board's fitted channels once a frame came; MAVLink: the
        configured ones)."""
        axes: tuple[int, ...] | None = self.driver.axes
        return axes

    def check(self) -> None:
        if self.device is not None and not Path(self.device).exists():
            raise DeviceError(f"{self.device}: no such device (is the sampler board plugged in?)")

    def open(self) -> None:
        if self.request_hz > 0:
            self.driver.request_rate_hz = self.request_hz
        self.driver.open()

    def read_block(self, timeout_s: float) -> SampleBlock:
        block: SampleBlock = self.driver.read_block(timeout_s)
        return block

    def close(self) -> None:
        self.driver.close()

    def counters_dict(self) -> dict[str, int]:
        c = self.driver.counters
        return dict(c.as_dict()) if hasattr(c, "as_dict") else {k: getattr(c, k) for k in c.__dataclass_fields__}


def signing_key(cfg: DaemonConfig) -> bytes | None:
    """The MAVLink signing key of ``cfg.signing_key`` (None without one)."""
    if not cfg.signing_key:
        return None
    from gyrod.mavlink.signing import load_key  # noqa: PLC0415

    return load_key(cfg.signing_key)


#: ``--out`` kinds that are files (the others are MAVLink URLs)
FILE_SINKS = ("csv:", "mcap:")


def open_sink(cfg: DaemonConfig, url: str) -> Any:
    """The output of one ``--out`` value: ``csv:PATH`` (:class:`~gyrod.outputs.files.CsvSink`),
    ``mcap:PATH`` (:class:`~gyrod.outputs.mcap_sink.McapSink`), else a MAVLink URL
    (:class:`~gyrod.outputs.mavout.MavlinkSink` with the configured ids and signing key); each
    package imported only when its output is asked for."""
    if url.startswith("csv:"):
        from gyrod.outputs.files import CsvSink  # noqa: PLC0415 (pyarrow only when a CSV is written)

        return CsvSink(url[4:])
    if url.startswith("mcap:"):
        from gyrod.outputs.mcap_sink import McapSink  # noqa: PLC0415 (mcap only when an MCAP is written)

        return McapSink(url[5:])
    from gyrod.outputs.mavout import MavlinkSink  # noqa: PLC0415 (pymavlink only when needed)

    return MavlinkSink(url, system_id=cfg.system_id, component_id=cfg.component_id, imu_id=cfg.imu_id,
                       signing_key=signing_key(cfg))


def make_source(cfg: DaemonConfig) -> tuple[Source, type[BaseException]]:
    """The configured input and the exception class it raises when its device goes away."""
    want = parse_axes(cfg.axes) if cfg.axes else None
    if cfg.replay:
        # --message and --imu-instance choose the stream of a log too; the default message
        # (RAW_IMU) leaves the choice to the log's own order (its first IMU stream)
        message = None if cfg.message == FIELDS["message"].default else cfg.message
        return (ReplaySource(cfg.replay, cfg.speed_factor, cfg.loop, want, cfg.topic, cfg.bag_time,
                             message, cfg.imu_instance), DeviceError)
    if cfg.port:
        from gyrod.drivers.adxrs300 import AdcModel  # noqa: PLC0415
        from gyrod.drivers.serial_port import DeviceLost, SerialDriver  # noqa: PLC0415

        adc = AdcModel(bits=cfg.adc_bits, vref_v=cfg.adc_vref_v, null_v=cfg.null_v,
                       sensitivity_v_per_dps=cfg.sensitivity_v_per_dps)
        return DriverSource(SerialDriver(cfg.port, cfg.format, adc, cfg.baud, axes=want), device=cfg.port), DeviceLost
    from gyrod.drivers.mavlink_in import DeviceLost as MavLost  # noqa: PLC0415
    from gyrod.drivers.mavlink_in import ImuMessage, ImuSource, MavlinkDriver, RawImuUnits  # noqa: PLC0415

    src = ImuSource(
        message=ImuMessage(cfg.message), instance=cfg.imu_instance,
        system_id=cfg.source_system or None, component_id=cfg.source_component or None,
        raw_units=RawImuUnits(cfg.raw_imu_units),
        counts_to_rad_s=cfg.raw_imu_counts_to_rad_s or None,
        axes=want or ALL_AXES,
    )
    drv = MavlinkDriver(cfg.mavlink or "", src, system_id=cfg.system_id, component_id=cfg.component_id,
                        signing_key=signing_key(cfg), allow_unsigned=cfg.allow_unsigned)
    return DriverSource(drv, request_hz=cfg.request_hz), MavLost


@dataclass
class Timers:
    """When each periodic duty is next due (``time.monotonic`` seconds)."""

    heartbeat: float = 0.0
    diag: float = 0.0
    status: float = 0.0

    def next_due(self, now: float, limit: float, status_on: bool) -> float:
        """The earliest of them after ``now`` (the status line's only when it is on; one
        that is not running, left in the past, does not count), at the latest ``limit``."""
        times = (self.heartbeat, self.diag, self.status) if status_on else (self.heartbeat, self.diag)
        return min([limit, *(t for t in times if t > now)])


class Daemon:
    """One run of the daemon over a validated :class:`DaemonConfig`."""

    def __init__(self, cfg: DaemonConfig, *, status_stream: Any = None) -> None:
        self.cfg = cfg
        saved = read_state(cfg.state_file) if cfg.state_file else None
        self.pipeline = Pipeline(PipelineSettings(
            method=cfg.method, method_settings=cfg.method_settings, warmup_s=cfg.warmup_s, refit_s=cfg.refit_s,
            ring_capacity=cfg.ring_capacity, refit_window=cfg.ring_capacity, long_gap_s=cfg.long_gap_s,
            sensor=cfg.sensor, warmup_min_s=cfg.warmup_min_s, axes=None), saved=saved)
        self._saved_version = self.pipeline.model_version  # the model version last written to state_file
        self.state_writes = 0
        self.state_write_errors = 0
        self.source, self.lost_error = make_source(cfg)
        self.mav_sinks: list[Any] = []
        self.csv_sinks: list[CsvSink | McapSink] = []  # the file outputs: csv:PATH, mcap:PATH
        self.recorder: Recorder | TlogRecorder | None = None
        self.diagnostics: list[Any] = []  # sinks with write(OutputBlock, daemon), tick, log_notices (rerun)
        self.stop_requested = False
        self.started = time.monotonic()
        self.last_sample_wall = self.started
        self.reconnects = 0
        self.input_down = False
        self.internal_errors = 0
        self._failed_this_round = False
        self.last_out: OutputBlock | None = None
        self._rows_step: CompiledPath | None = None  # the compiled path when it applies (open_endpoints)
        self._next_slow_ns = 0  #: when the compiled path's wake-ups hand back to the slow duties (monotonic ns)
        self._timers = Timers()
        self._status_stream = status_stream
        self._status_on = cfg.status == "on" or (cfg.status == "auto" and sys.stderr.isatty())
        self._status: StatusLine | None = None  # made at the first draw (the stream may be set late)

    # -- endpoints ------------------------------------------------------------------------
    def open_endpoints(self) -> None:
        """Input checked, kernels compiled, sinks opened, then the input opened: a missing
        log or device fails before any output file is created, and nothing arrives before
        the loop can take it."""
        self.source.check()
        prepare(self.cfg.method, **self.cfg.method_settings)
        mavlink_out = any(not url.startswith(FILE_SINKS) for url in self.cfg.out)
        # the MAVLink driver says whether its compiled parser reads the link (RAW_IMU, three axes)
        mavlink_in = bool(self.cfg.mavlink) and isinstance(self.source, DriverSource) and self.source.driver.compiled
        if self.cfg.port or mavlink_out or self.cfg.method == "ms-rate" or mavlink_in:
            from gyrod.compiled_path.warm import prepare_run  # noqa: PLC0415

            prepare_run(serial=bool(self.cfg.port), mavlink_out=mavlink_out, ms_rate=self.cfg.method == "ms-rate",
                        mavlink_in=mavlink_in)
        for url in self.cfg.out:
            sink = open_sink(self.cfg, url)
            (self.csv_sinks if url.startswith(FILE_SINKS) else self.mav_sinks).append(sink)
        if self.cfg.record and isinstance(self.source, DriverSource) and self.cfg.mavlink:
            from gyrod.outputs.files import TlogRecorder  # noqa: PLC0415

            tlog = TlogRecorder(self.cfg.record)  # MAVLink in: the messages themselves, as a tlog
            self.source.driver.tap = tlog.add
            self.recorder = tlog
        elif self.cfg.record:
            from gyrod.outputs.files import Recorder  # noqa: PLC0415

            self.recorder = Recorder(self.cfg.record)
        if self.cfg.rerun != "off":
            from gyrod.outputs.rerun_sink import RerunSink  # noqa: PLC0415

            self.diagnostics.append(RerunSink.from_spec(self.cfg.rerun, self.cfg))
        self._rows_step = self._compiled_path()
        self.source.open()

    def _compiled_path(self) -> CompiledPath | None:
        """The compiled path (:func:`gyrod.compiled_path.rows_host.compiled_path`) when this run can
        take it: a live input, MAVLink out only (no CSV sink, recorder or rerun, which read
        blocks); None otherwise (the block path)."""
        if self.csv_sinks or self.recorder is not None or self.diagnostics or not isinstance(self.source, DriverSource):
            return None
        from gyrod.compiled_path.rows_host import compiled_path  # noqa: PLC0415

        return compiled_path(self.source.driver, self.pipeline, self.mav_sinks, self.cfg.method)

    def close(self) -> None:
        """Write the state file (when a model is in force), then close everything, each on
        its own: one that fails is logged and the rest still close (the file sinks write
        what they hold and flush)."""
        self.pipeline.wait_refit()
        self.save_state(force=True)
        self.pipeline.close()
        closables = [self.source, *self.mav_sinks, *self.csv_sinks, *self.diagnostics]
        if self.recorder is not None:
            closables.append(self.recorder)
        for c in closables:
            try:
                c.close()
            except OSError as e:
                log.error("closing %s failed: %s", type(c).__name__, e)

    # -- saved state -------------------------------------------------------------------------
    def save_state(self, force: bool = False) -> bool:
        """Write the pipeline's state to ``state_file`` when its model changed since the last
        write (or ``force``, at exit); a failed write is logged in one line and counted,
        the old file stays.  True when written."""
        if not self.cfg.state_file:
            return False
        version = self.pipeline.model_version
        if not force and version == self._saved_version:
            return False
        state = self.pipeline.export_state()
        if state is None:
            return False
        try:
            write_state(self.cfg.state_file, state)
        except OSError as e:
            self.state_write_errors += 1
            log.warning("cannot write the state file %s: %s (the previous one is kept)", self.cfg.state_file, e)
            return False
        self._saved_version = version
        self.state_writes += 1
        return True

    def _send_notices(self) -> None:
        """The pipeline's notices (logged where they arose) as STATUSTEXT on every MAVLink
        output and into every diagnostics sink's event log (rerun's health/events)."""
        notices = self.pipeline.pop_notices()
        for n in notices:
            for m in self.mav_sinks:
                m.send_statustext(int(n.severity), n.text)
        for d in self.diagnostics:
            d.log_notices(notices)

    # -- state -----------------------------------------------------------------------------
    @property
    def heartbeat_state(self) -> Any:
        from gyrod.outputs.mavout import SinkState  # noqa: PLC0415

        now = time.monotonic()
        if self.input_down or now - self.last_sample_wall > STALL_S:
            return SinkState.CRITICAL
        return SinkState.ACTIVE if self.pipeline.state is PipelineState.ACTIVE else SinkState.BOOT

    def request_stop(self, signum: int, frame: FrameType | None) -> None:
        del frame
        try:
            name = signal.Signals(signum).name
        except ValueError:
            name = f"signal {signum}"
        if self.stop_requested:
            log.info("%s again: still stopping (finishing the refit and flushing the outputs)", name)
        else:
            log.info("%s: stopping", name)
        self.stop_requested = True

    # -- loop ------------------------------------------------------------------------------
    def _read(self) -> SampleBlock:
        try:
            block = self.source.read_block(READ_TIMEOUT_S)
        except self.lost_error as e:
            self._input_lost(e)
            return SampleBlock.empty()
        if len(block):
            self.last_sample_wall = time.monotonic()
        return block

    def _input_lost(self, e: BaseException) -> None:
        if not self.input_down:
            log.warning("input lost: %s; reconnecting (backoff up to %.0f s)", e, RECONNECT_MAX_S)
        self.input_down = True
        self._reconnect()

    def _serve(self, path: CompiledPath) -> None:
        """One iteration of :meth:`run` on the compiled path (:class:`CompiledPath`,
        docs/hotpath.md): the wake-ups until the slow duties are due in one compiled call (the
        bytes read straight into the compiled decoder, its rows filtered in place by the
        pipeline's compiled steady state, encoded and sent, with no block and no Python object
        per sample), then the input's own duties.  Rows that need the block path (warm-up, a
        defect, a gap...) take it here, unchanged, so the output is the same either way; a lost
        input is reconnected."""
        try:
            n = path.serve(self._next_slow_ns)
        except self.lost_error as e:
            self._input_lost(e)
            return
        now = time.monotonic()
        if n:
            self.last_sample_wall = now
            if n < 0:
                self._rows_as_block(path, -n)
            else:
                self.last_out = None  # the diagnostics ask the compiled path for the last row
        path.duties(now)

    def _rows_as_block(self, path: CompiledPath, n: int) -> None:
        """Rows 0..n-1 of the compiled path's last wake-up through the block path."""
        block = path.rows_block(n)
        out = self._guard("pipeline", partial(self.pipeline.process, block), None)
        for component, write in self._outputs(block, out):
            self._guard(component, write, None)

    def _slow_duties(self, now: float) -> None:
        """What every iteration of :meth:`run` does after the samples: notices, the state
        file (written only when the model changed), the timers."""
        if self.pipeline.notices:
            self._guard("notices", self._send_notices, None)
        self._guard("state file", self.save_state, False)
        self._guard("timers", partial(self._tick, now), None)

    def _learn_axes(self) -> None:
        """Hand the source's axes to the pipeline (and the recorder) once it knows them:
        before the first block is processed.  A saved state the pipeline loads then is the
        one on disk: nothing to write back."""
        axes = self.source.axes
        if axes is None:
            return
        self.pipeline.set_axes(axes)
        self._saved_version = self.pipeline.model_version
        if self.recorder is not None:
            from gyrod.outputs.files import Recorder  # noqa: PLC0415 (loaded already: a recorder is open)

            if isinstance(self.recorder, Recorder):
                self.recorder.axes = axes
        log.info("gyro axes: %s", axes_name(axes))

    def _reconnect(self) -> None:
        delay = 0.05
        while not self.stop_requested:
            self._tick(time.monotonic())
            try:
                self.source.close()
                self.source.open()
            except (self.lost_error, DeviceError, OSError):
                time.sleep(delay)
                delay = min(delay * 2, RECONNECT_MAX_S)
                continue
            self.reconnects += 1
            self.input_down = False
            log.warning("input back after reconnect #%d", self.reconnects)
            return

    def _outputs(self, block: SampleBlock, out: OutputBlock | None) -> list[tuple[str, Callable[[], object]]]:
        """(component name, write) for every sink this iteration: the recorder gets every
        input block (even when the pipeline failed), the others the filtered samples."""
        steps: list[tuple[str, Callable[[], object]]] = []
        if self.recorder is not None and len(block):
            steps.append((f"record {self.cfg.record}", partial(self.recorder.write, block)))
        if out is None or len(out) == 0:
            return steps
        self.last_out = out
        if self._rows_step is not None:
            self._rows_step.forget_last()
        for m in self.mav_sinks:
            steps.append((f"output {m.url}", partial(m.send_samples, out.t_us, out.rate_rad_s, out.temp_c, out.flags)))
        for c in self.csv_sinks:
            steps.append((f"output {c.spec}", partial(c.write, out)))
        for d in self.diagnostics:
            steps.append((f"diagnostics {type(d).__name__}", partial(d.write, out, self)))
        return steps

    def _tick(self, now: float) -> None:
        t = self._timers
        if now >= t.heartbeat and self.mav_sinks:
            t.heartbeat = now + HEARTBEAT_PERIOD_S
            state = self.heartbeat_state
            for m in self.mav_sinks:
                m.send_heartbeat(state)
        if now >= t.diag:  # in every mode: the output flows in every mode
            t.diag = now + DIAG_PERIOD_S
            self._send_diagnostics(now)
        for d in self.diagnostics:
            d.tick(self)  # health and state changes, also while no sample is output
        files: list[CsvSink | McapSink | Recorder | TlogRecorder] = [*self.csv_sinks,
                                                                     *([self.recorder] if self.recorder else [])]
        for f in files:
            f.flush_if_due()  # at most a second of rows in user space, even when input stops
        if self._status_on and now >= t.status:
            t.status = now + STATUS_PERIOD_S
            self._status_line()

    def _send_diagnostics(self, now: float) -> None:
        if not self.mav_sinks:
            return
        ms = int((now - self.started) * 1000)
        c = self.pipeline.counters
        values: dict[str, float] = {"in_errors": float(c.not_finite + c.saturated + c.out_of_order
                                                       + c.duplicates + c.samples_missing)}
        values["model_src"] = 1.0 if self.pipeline.model_source is ModelSource.SAVED else 0.0
        values["out_mode"] = OUT_MODE_VALUE[self.pipeline.mode]
        last = self._last_axes()
        if last is not None:
            flags, axes = last
            for a, axis in enumerate("xyz"):
                got = axes.get(a)
                if got is None:  # an axis the input does not measure: nothing to report
                    continue
                values[f"bias_{axis}"], values[f"alpha_{axis}"], vib_hz = got
                # 1: the output on that axis is 0 (or the vibration line) because it is judged still
                values[f"still_{axis}"] = 1.0 if flags & SampleFlag.still(a) else 0.0
                values[f"vib_hz_{axis}"] = vib_hz
        for m in self.mav_sinks:
            m.send_named_floats(values, ms)  # one compiled call, one datagram

    def _last_axes(self) -> tuple[int, dict[int, tuple[float, float, float]]] | None:
        """The newest output's last sample as the diagnostics report it: its flags and, per
        axis the input measures, (bias rad/s, alpha, vibration line Hz); from the block
        path's last block, or read straight from the rows path's last row."""
        if self.last_out is None and self._rows_step is not None:
            # a row of the steady state still in force, its input still in the decoder that gave it
            got = self._rows_step.last_diagnostics()
            if got is not None:
                return got
        last = self.last_out
        if last is None or not len(last):
            return None
        axes = {a: (float(ax.bias_rad_s[-1]), float(ax.alpha[-1]), float(ax.vib_hz_array[-1]))
                for a, ax in enumerate(last.axes) if ax is not None}
        return int(last.flags[-1]), axes

    def _status_line(self) -> None:
        c = self.pipeline.counters
        elapsed = max(time.monotonic() - self.started, 1e-9)
        p = self.pipeline
        state = p.state.value
        if p.state is PipelineState.WARMUP:
            state += f" {100 * p.warmup_progress:3.0f}%"
            if p.warmup_reason:
                state = "warmup FAILED"
        elif p.model_source is ModelSource.SAVED:
            state += " (saved)"
        if self.input_down:
            state = "INPUT LOST"
        mode = p.mode.value
        if p.mode is OutputMode.UNMODELLED:
            mode += f" (bias: {p.bias_source.value})"
        src = self.source.counters_dict()
        crc = src.get("crc_errors", 0) + src.get("checksum_errors", 0)
        axes = axes_name(self.pipeline.axes) if self.pipeline.axes is not None else "?"
        line = (f"\rgyrod {state:12s} axes {axes:3s} in {c.samples_in / elapsed:7.1f}/s "
                f"out {c.samples_out / elapsed:7.1f}/s {mode} "
                f"dropped {c.not_finite + c.saturated + c.out_of_order + c.duplicates} gaps {c.gaps} "
                f"crc {crc} reconnects {self.reconnects}")
        if self.pipeline.warmup_reason:
            line += f" | {self.pipeline.warmup_reason}"
        if self._status is None:
            self._status = StatusLine(self._status_stream or sys.stderr)
            self._status.attach()
        self._status.show(line[1:])

    def summary(self) -> dict[str, Any]:
        p = self.pipeline
        stretch = p.last_stretch
        return {
            "axes": None if p.axes is None else axes_name(p.axes),
            "pipeline": p.counters.as_dict(),
            "timing": None if p.timing is None else {
                "kind": p.timing.kind.value, "rate_hz": p.timing.rate_hz, "jitter_p99_us": p.timing.jitter_p99_us,
                "text": p.timing.describe()},
            "warmup": {
                "state": p.state.value, "source": p.model_source.value, "reason": p.warmup_reason,
                "stretch_t0_us": None if stretch is None else stretch.t0_us,
                "stretch_t1_us": None if stretch is None else stretch.t1_us,
                "longest_still_s": p.guard.longest_s,
                "longest_still_samples": p.guard.longest_samples,
            },
            "modes": self.mode_shares(),
            "state_file": {"path": self.cfg.state_file, "writes": self.state_writes,
                           "write_errors": self.state_write_errors},
            "input": self.source.counters_dict(),
            "outputs": {getattr(m, "url", "mavlink"): vars(m.counters) for m in self.mav_sinks},
            "reconnects": self.reconnects,
            "internal_errors": self.internal_errors,
            "wall_s": time.monotonic() - self.started,
        }

    def mode_shares(self) -> dict[str, Any]:
        """Samples output in each mode (:class:`OutputMode`), and each one's share of all
        samples output (0 before any), with where the unmodelled output's bias came from now."""
        c = self.pipeline.counters
        counts = {OutputMode.UNMODELLED.value: c.unmodelled_out, OutputMode.SAVED_MODEL.value: c.saved_model_out,
                  OutputMode.FILTERED.value: c.samples_out - c.unmodelled_out - c.saved_model_out}
        total = max(c.samples_out, 1)
        return {"samples": counts, "share": {k: v / total for k, v in counts.items()},
                "now": self.pipeline.mode.value, "unmodelled_bias": self.pipeline.bias_source.value}

    def _guard(self, component: str, step: Callable[[], T], fallback: T) -> T:
        """Run one component's step; the one broad ``except`` of the code base.  An
        unexpected error is logged with the component's name and counted, and the loop
        carries on with ``fallback`` (each sink is guarded on its own, so one failing sink
        costs the others nothing).  GyrodError (configuration, device) propagates."""
        try:
            return step()
        except GyrodError:
            raise
        except Exception:  # noqa: BLE001 -- the supervisor: log with the component, carry on
            self.internal_errors += 1
            self._failed_this_round = True
            log.exception("unexpected error in %s", component)
            return fallback

    def run(self) -> int:
        """The supervisor loop (input -> pipeline -> each sink -> timers), the one loop of the
        daemon (on the compiled path an iteration is one call of its compiled loop); returns the exit
        code: 0, or 1 after ``MAX_CONSECUTIVE_ERRORS`` iterations in a row with an error."""
        consecutive = 0
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.request_stop)
        empty = SampleBlock.empty()
        while not self.stop_requested and not self.source.finished:
            self._failed_this_round = False
            path = self._rows_step
            if path is not None and path.ready():
                # the wake-ups until the slow duties are due, then those duties (notices, the
                # state file, the timers): when a timer is due and at least every
                # ROWS_SLOW_PERIOD_S, not per sample
                self._guard("input", partial(self._serve, path), None)
                now = time.monotonic()
                if time.monotonic_ns() >= self._next_slow_ns:  # one clock (CLOCK_MONOTONIC), in s and ns
                    self._slow_duties(now)
                    self._next_slow_ns = int(self._timers.next_due(now, now + ROWS_SLOW_PERIOD_S,
                                                                   self._status_on) * 1e9)
            else:
                block = self._guard("input", self._read, empty)
                if self.pipeline.axes is None:
                    self._guard("axes", self._learn_axes, None)
                out = self._guard("pipeline", partial(self.pipeline.process, block), None)
                for component, write in self._outputs(block, out):
                    self._guard(component, write, None)
                self._slow_duties(time.monotonic())
            consecutive = consecutive + 1 if self._failed_this_round else 0
            if consecutive >= MAX_CONSECUTIVE_ERRORS:
                log.error("giving up after %d iterations in a row with an unexpected error", consecutive)
                return EXIT_INTERNAL
        self.pipeline.wait_refit()
        if self.source.finished:
            self.pipeline.finish()  # a warm-up that did not complete says why, once
        self._guard("notices", self._send_notices, None)
        if self._status_on:
            self._status_line()
            assert self._status is not None
            self._status.finish()
            self._status.detach()
        return EXIT_OK
