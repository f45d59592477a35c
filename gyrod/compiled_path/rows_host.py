"""The host side of :mod:`gyrod.compiled_path.rows_kernel`: the compiled path of the daemon as one
object (:class:`RowsStep`), the wake-ups until a deadline in one compiled loop
(:meth:`RowsStep.serve`), or one read, one compiled call, one send (:meth:`RowsStep.run_once`).

A :class:`RowsStep` joins three components, each holding its state as the arrays the kernels
work on: the input's decoder (:class:`SerialInput`: the serial driver's compiled decoder;
:class:`RawImuInput`: the MAVLink driver's compiled RAW_IMU parser on its UDP socket), the
pipeline's compiled steady state (``ms-rate``) and the one MAVLink sink's HIGHRES_IMU encoder.
Adding an input kind is one component here and one decoder tuple in the kernel; the step,
the loop and the bookkeeping are the same.  The call's arguments are built once and reused
while every array they hold is still the one in use (a reopen, a refit landing, a buffer
grown: built again), so the Python around the call stays a few attribute reads.  Rows the
steady state refuses are handed back (:meth:`RowsStep.rows_block`) for the block path.

:func:`compiled_path` chooses it once, when the endpoints open, from the input kind, the
method and the outputs; where it does not apply the daemon keeps its block path.
"""

from __future__ import annotations

import os
import select
import socket
import sys
import time
from typing import Any

import numpy as np

from gyrod.compiled_path.rows_kernel import (
    N_SERVE_INTS,
    N_STEP_INTS,
    PEER_KNOWN,
    PEER_WORDS,
    RowsCode,
    ServeCode,
    ServeInt,
    StepInt,
    raw_imu_rows_serve,
    raw_imu_rows_step,
    serial_rows_serve,
    serial_rows_step,
)
from gyrod.drivers.adxrs300 import serial_kernel
from gyrod.drivers.adxrs300.serial_kernel import CARRY_BYTES, required_capacity
from gyrod.estimators import jit
from gyrod.hotpath import active_kernel, mavlink_kernel
from gyrod.samples import SampleBlock

#: bytes read per wake-up at most from a serial port (a backlog is read over several
#: wake-ups; the arrays the call writes are sized for this, not for the driver's whole read chunk)
MAX_READ_BYTES = 4096
#: bytes of one datagram at most (UDP's limit; a longer one is cut, as ``recvfrom`` cuts it)
MAX_DATAGRAM_BYTES = 65536

_ROWS = int(StepInt.ROWS)
_FILTERED = int(StepInt.FILTERED)
_BYTES = int(StepInt.BYTES)
_SENT = int(RowsCode.SENT)
_NONE = int(RowsCode.NONE)
_REFUSED = int(RowsCode.REFUSED)
_DUE = int(RowsCode.DUE)
_UNENCODABLE = int(RowsCode.UNENCODABLE)
_FIRST_BAD = int(mavlink_kernel.EncState.FIRST_BAD)
#: ``struct pollfd`` (int fd; short events; short revents), native byte order
POLLFD_DTYPE = np.dtype([("fd", np.int32), ("events", np.int16), ("revents", np.int16)])
#: where :meth:`RowsStep.serve` can run its loop in compiled code (the C calls it makes,
#: ``__errno_location`` and the clock's id, are Linux's)
SERVES = sys.platform.startswith("linux")
#: the longest wait of :meth:`RowsStep.serve`'s fallback (``run_once``) per call
READ_WAIT_S = 0.05


def available() -> bool:
    """True when the fused call can run here: it and the kernels it calls all come from
    libraries built ahead of time, or all from numba's JIT (a library holds its own compiled
    copies of the kernels it calls; a JIT kernel cannot call a library's)."""
    if jit.is_compiled_library_kernel(serial_rows_step):
        return True
    callees = (serial_kernel.decode_serial, active_kernel.ms_rate_active, mavlink_kernel.encode_highres_imu_block,
               mavlink_kernel.parse_mavlink_chunks)
    return not any(jit.is_compiled_library_kernel(k) for k in callees)


class SerialInput:
    """The serial decoder component: a :class:`gyrod.drivers.serial_port.SerialDriver`'s
    compiled decoder, read through the driver's one accessor (``compiled_port``, taken again
    at every :meth:`ready`: a reopen's fresh decoder and descriptor are taken up there)."""

    serve_kernel = staticmethod(serial_rows_serve)  # (a dispatcher is a descriptor: not bound)
    step_kernel = staticmethod(serial_rows_step)
    max_read = MAX_READ_BYTES

    def __init__(self, driver: Any) -> None:
        from gyrod.drivers.adxrs300 import WireFormat  # noqa: PLC0415
        from gyrod.drivers.adxrs300.serial_kernel import SerialFormat  # noqa: PLC0415

        self.driver = driver
        self.port: Any = None
        fmt = SerialFormat.BINARY if driver.wire_format is WireFormat.BINARY else SerialFormat.ASCII
        #: rows one read can complete (a reopen's fresh decoder has the same wire format)
        self.capacity = required_capacity(fmt, CARRY_BYTES, MAX_READ_BYTES) + 1
        #: the loop's sender words (:data:`PEER_WORDS`): unused by a serial port, which has no sender
        self.peer = np.zeros(PEER_WORDS, np.int64)

    def ready(self) -> bool:
        """The driver may be read by the compiled path (``SerialDriver.compiled_port``)."""
        self.port = self.driver.compiled_port()
        return self.port is not None

    def current(self) -> Any:
        """The decoder in use (a reopen replaces it)."""
        return None if self.port is None else self.port.decoder

    def key(self) -> tuple[Any, ...]:
        """The objects the component's tuple is built from (built again when one changes)."""
        d = self.port.decoder
        return d, d.work, d.out_t_us

    def args(self) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """(the serial component's tuple of :func:`serial_rows_step`, the objects it came from)."""
        d = self.port.decoder
        return ((d.work, d.state, d.out_t_us, d.out_seq, d.out_rate_rad_s, d.out_temp_c, d.out_flags, int(d.fmt),
                 d.lo_hi, d.model, d.out_counts, d.counts), (d, d.work, d.out_t_us))

    def rows(self) -> tuple[Any, Any, Any, Any]:
        """The row arrays of the last decode: t_us, rate_rad_s, temp_c, flags."""
        dec = self.port.decoder
        return dec.out_t_us, dec.out_rate_rad_s, dec.out_temp_c, dec.out_flags

    def fd(self) -> int:
        return -1 if self.port is None else int(self.port.fd)

    def read(self, timeout_s: float) -> int:
        """Up to :data:`MAX_READ_BYTES` into the decoder's work buffer after its held tail."""
        port = self.port
        return int(port.read(port.decoder.free_space(), timeout_s, MAX_READ_BYTES))

    def decode(self, nb: int) -> int:
        return int(self.port.decoder.decode_in_place(nb))

    def taken(self, n: int) -> None:
        """Rows 0..n-1 used as they are: the driver's numbering advances to the last."""
        if n:
            dec = self.port.decoder
            self.port.taken_to(int(dec.out_seq[n - 1]), int(dec.out_t_us[n - 1]))

    def served(self, io: list[int], code: int) -> None:
        if io[ServeInt.WAKEUPS]:
            self.port.taken_to(io[ServeInt.LAST_SEQ], io[ServeInt.LAST_T_US])
        if code == ServeCode.READ_FAILED:
            self.port.lost(io[ServeInt.ERRNO])  # raises DeviceLost

    def rows_block(self, n: int) -> SampleBlock:
        """Rows 0..n-1 of the last decode as the block the driver's ``read_block`` would give."""
        block: SampleBlock = self.port.finish(self.port.decoder.rows_block(n))
        return block

    def duties(self, now: float) -> None:
        """The driver's slow duties: none for serial."""


class RawImuInput:
    """The RAW_IMU decoder component: a :class:`gyrod.drivers.mavlink_in.MavlinkDriver`'s
    compiled parser on its listening UDP socket (``link``: :meth:`MavlinkDriver.compiled_link`),
    one datagram a read (``recvfrom``: a new sender is handed to the driver, which greets it).
    The driver's Python duties (heartbeat, rate requests, counters) run in :meth:`duties` and
    after every return of the loop; signing is verified in the parser as on the block path
    (the guard that learns a stream's timestamp only from a good signature)."""

    serve_kernel = staticmethod(raw_imu_rows_serve)
    step_kernel = staticmethod(raw_imu_rows_step)
    max_read = MAX_DATAGRAM_BYTES

    def __init__(self, driver: Any) -> None:
        self.driver = driver
        self.link: Any = None
        #: rows one datagram (after a held tail) can give
        self.capacity = (CARRY_BYTES + MAX_DATAGRAM_BYTES) // mavlink_kernel.MIN_RAW_IMU_FRAME + 1
        self.peer = np.zeros(PEER_WORDS, np.int64)
        self._peer_bytes = self.peer.view(np.uint8)

    def ready(self) -> bool:
        """The driver's link is open and readable by the compiled path (a reopen is taken up)."""
        try:
            link = self.driver.compiled_link()
        except RuntimeError:  # not open (being reconnected)
            return False
        if link is None:
            return False
        if self.link is None or link.fd != self.link.fd or link.parser is not self.link.parser:
            self.peer[:] = 0  # a new socket: its first sender is new
        self.link = link
        return True

    def key(self) -> tuple[Any, ...]:
        """The objects the component's tuple is built from (built again when one changes)."""
        parser = self.link.parser
        return parser, parser.work, parser.out_t_us

    def args(self) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        parser = self.link.parser
        args = parser.rows_args(self.capacity)
        return args, (parser, parser.work, parser.out_t_us)

    def current(self) -> Any:
        return None if self.link is None else self.link.parser

    def rows(self) -> tuple[Any, Any, Any, Any]:
        p = self.link.parser
        return p.out_t_us, p.out_rate, p.out_temp, p.out_flags

    def fd(self) -> int:
        return int(self.link.fd)

    def read(self, timeout_s: float) -> int:
        """One datagram into the parser's work buffer after its held tail (0: none came)."""
        parser, fd = self.link.parser, self.link.fd
        ready, _, _ = select.select([fd], [], [], timeout_s)
        if not ready:
            return 0
        held = int(parser.state[mavlink_kernel.ParseState.HELD])
        sock = socket.socket(fileno=fd)  # a view of the driver's socket: detached, never closed here
        try:
            nb, addr = sock.recvfrom_into(parser.work.data[held:], MAX_DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return 0
        finally:
            sock.detach()
        self.link.peer_seen(addr)
        if nb == 0:
            return 0
        return int(nb)

    def decode(self, nb: int) -> int:
        parser = self.link.parser
        args = parser.rows_args(self.capacity)
        args[7][0] = nb
        n = mavlink_kernel.parse_mavlink_chunks(args[0], nb, args[7], args[8], args[1], *args[9:17], args[2],
                                                args[4], args[5], args[6], args[17])
        self.link.sync()
        return int(n)

    def taken(self, n: int) -> None:
        self.link.sync()

    def served(self, io: list[int], code: int) -> None:
        link = self.link
        link.sync()
        if io[ServeInt.NEW_PEER] or io[ServeInt.READS]:
            b = self._peer_bytes[PEER_KNOWN * 8 : PEER_KNOWN * 8 + 8]  # the known sender: struct sockaddr_in
            if int.from_bytes(b[0:2].tobytes(), sys.byteorder) == socket.AF_INET:
                link.peer_seen((socket.inet_ntoa(b[4:8].tobytes()), int.from_bytes(b[2:4].tobytes(), "big")))
        if code == ServeCode.READ_FAILED:
            from gyrod.drivers.mavlink_in import DeviceLost  # noqa: PLC0415

            err = io[ServeInt.ERRNO]
            raise DeviceLost(f"{self.driver.url}: link lost: errno {err}")

    def rows_block(self, n: int) -> SampleBlock:
        block: SampleBlock = self.link.parser.rows_block(n)
        return block

    def duties(self, now: float) -> None:
        """The driver's heartbeat and rate request, when due."""
        if self.link is not None:
            self.link.duties(now)


class HighresOutput:
    """The encoder component: a :class:`gyrod.outputs.mavout.MavlinkSink`'s HIGHRES_IMU
    encoder and socket, through the sink's one accessor (``compiled_output``), with the
    sink's counting and drop rules for what the compiled loop sent itself."""

    def __init__(self, sink: Any) -> None:
        self.out = sink.compiled_output()
        self.encoder = self.out.encoder

    def fd(self) -> int:
        return int(self.out.fd)

    def served(self, messages: int, datagrams: int, nbytes: int) -> None:
        """The compiled loop sent ``datagrams`` datagrams of ``messages`` HIGHRES_IMU,
        ``nbytes`` bytes: counted as the sink counts its own."""
        c = self.out.counters
        c.sent += messages
        c.datagrams += datagrams
        c.bytes_sent += nbytes

    def send_failed(self, n_messages: int, err: int) -> None:
        """The compiled loop's ``send`` of a datagram of ``n_messages`` failed with ``err``."""
        self.out.dropped(n_messages, OSError(err, os.strerror(err)))

    def send_encoded(self, n: int, nbytes: int) -> int:
        """n frames the step encoded, ``nbytes`` long, sent as the sink sends them when they fit
        one datagram and none was refused; the messages sent, or -1 when the rows are needed
        (:meth:`send_rows` with ``encoded``)."""
        out = self.out
        if 0 < n <= out.frames_per_datagram and nbytes > 0 and self.encoder.state[_FIRST_BAD] < 0:
            return n if out.send(self.encoder.out.data[:nbytes], n) else 0
        return -1

    def send_rows(self, t_us: Any, rate_rad_s: Any, temp_c: Any, flags: Any, encoded: bool) -> int:
        sent: int = self.out.send_rows(t_us, rate_rad_s, temp_c, flags, encoded)
        return sent


class RowsStep:
    """The compiled path: ``source`` (:class:`SerialInput` or :class:`RawImuInput`),
    ``pipeline`` (:class:`gyrod.pipeline.Pipeline`, ``ms-rate``), one MAVLink ``sink``
    (:class:`gyrod.outputs.mavout.MavlinkSink`, as :class:`HighresOutput`) out.  :meth:`serve` until a deadline (the
    daemon's loop), :meth:`run_once` for one wake-up, :meth:`rows_block` for rows handed
    back, :meth:`duties` for the input's slow duties."""

    def __init__(self, source: Any, pipeline: Any, sink: Any) -> None:
        from gyrod.outputs.mavout import ROWS_TEMP_MASK  # noqa: PLC0415

        self.source, self.pipeline = source, pipeline
        self.steady = pipeline.steady_state  # the pipeline's compiled steady state (one object for its life)
        self.output = HighresOutput(sink)
        self.step = np.zeros(N_STEP_INTS, np.int64)
        self._temp_mask = int(ROWS_TEMP_MASK)
        self._capacity = source.capacity
        self._key: tuple[Any, ...] = ()  # the objects the arguments below were built from
        self._args: tuple[Any, ...] = ()
        self._call: Any = None
        self._serve: Any = None
        self.io = np.zeros(N_SERVE_INTS, np.int64)
        self._pollfd = np.zeros((), POLLFD_DTYPE)  # struct pollfd, in the machine's layout
        self._pollfd_bytes = self._pollfd.reshape(1).view(np.uint8)
        self._timespec = np.zeros(2, np.int64)
        self._peer = source.peer
        self.calls = 0  #: wake-ups that went through the fused call
        self.handed_back = 0  #: of them, rows the block path took (warm-up, defects, gaps, ...)
        self.resumed = 0  #: calls that stopped at a due line search (Python ran it and went on)
        self.served = 0  #: of them, those :meth:`serve` finished in compiled code (no Python)
        self.last_rows = 0  #: rows of the last wake-up that had any (the decoder's rows 0..last_rows-1)
        self._last: tuple[Any, Any, int] | None = None  # (steady state, decoder key, rows) of the last output

    # -- the daemon's side ----------------------------------------------------------------
    def ready(self) -> bool:
        """True when the next wake-ups may take the compiled path: the pipeline has its axes
        and a compiled steady state, and the input's component can be read by it."""
        return self.pipeline.axes is not None and self.steady.fast is not None and self.source.ready()

    def rows_block(self, n: int) -> SampleBlock:
        """Rows 0..n-1 of the last wake-up (a negative return of :meth:`serve`) as the block
        the block path takes."""
        return self.source.rows_block(n)

    def duties(self, now: float) -> None:
        """The input's slow duties (``time.monotonic`` seconds): the MAVLink driver's heartbeat."""
        self.source.duties(now)

    def last_diagnostics(self) -> tuple[int, dict[int, tuple[float, float, float]]] | None:
        """The last output row as the daemon's diagnostics report it (the steady state's
        ``last_diagnostics``), or None when no row of the steady state in force is held by
        the decoder still in use (a re-warm-up or a reopen since)."""
        last = self._last
        if last is None:
            return None
        fast, key, n = last
        if fast is not self.steady.fast or fast.rows != n or key is not self.source.current():
            return None
        got: tuple[int, dict[int, tuple[float, float, float]]] = fast.last_diagnostics()
        return got

    def forget_last(self) -> None:
        """The block path output since: :meth:`last_diagnostics` is not the newest any more."""
        self._last = None

    # -- the wake-ups -------------------------------------------------------------------
    def _bind(self, dec_args: tuple[Any, ...], dec_key: tuple[Any, ...], fast_args: tuple[Any, ...]) -> None:
        enc = self.output.encoder
        enc.ensure(self._capacity)
        args = (self.step, dec_args, fast_args, enc.kernel_args(self._temp_mask))
        step_k, serve_k = self.source.step_kernel, self.source.serve_kernel
        if jit.is_compiled_library_kernel(step_k):
            # checked once here (with placeholders for the per-call scalars), called unchecked
            args = step_k.checked((0, *args))[1:]
            serve_k.checked((0, 0, 0, 0, 1, 1, self.io, self._pollfd_bytes, self._timespec, self._peer, *args))
            self._call, self._serve = step_k.compiled, serve_k.compiled
        else:
            self._call, self._serve = step_k, serve_k
        self._args = args
        self._key = (*dec_key, fast_args, enc.out)

    def _bound_for(self, fast_args: tuple[Any, ...]) -> None:
        """The call's arguments built again when an array in them is no longer the one in use."""
        key = self._key
        if (key and key[-2] is fast_args and key[-1] is self.output.encoder.out
                and all(a is b for a, b in zip(key, self.source.key(), strict=False))):
            return
        dec_args, dec_key = self.source.args()
        self._bind(dec_args, dec_key, fast_args)

    def run_once(self, timeout_s: float) -> int:
        """One wake-up: wait up to ``timeout_s`` for bytes, read them, decode, filter and
        send what they complete.  Returns the rows sent on (> 0), 0 (none), or -n: n rows
        decoded that need the block path (:meth:`rows_block`: warm-up, a defect, a gap, a
        model left provisional).  Raises the driver's ``DeviceLost``."""
        src = self.source
        self._refresh()
        nb = src.read(timeout_s)
        if not nb:
            return 0
        fast_args = self.steady.rows_args(self._capacity)
        if fast_args is None:
            return self._hand_back(nb)
        self._bound_for(fast_args)
        self.calls += 1
        n = self._after_call(self._call(nb, *self._args))
        if n > 0:
            self._done(n)
        return n

    def serve(self, deadline_ns: int) -> int:
        """The wake-ups until ``deadline_ns`` (``time.monotonic_ns``) in one compiled call
        (``poll``, the input's read, the step and ``send`` in compiled code, the GIL
        released), returning early when a wake-up needs Python; :meth:`run_once`'s return
        contract, for all of them (the rows sent, or -n for the last one's rows that need
        the block path).  Falls back to :meth:`run_once` where the loop cannot run (an
        injected source, no steady state yet, not Linux).  Raises the driver's ``DeviceLost``."""
        src, pipeline = self.source, self.pipeline
        self._refresh()
        fd = src.fd()
        fast_args = self.steady.rows_args(self._capacity) if fd >= 0 and SERVES else None
        if fast_args is None:
            return self.run_once(max(0.0, min(READ_WAIT_S, (deadline_ns - time.monotonic_ns()) * 1e-9)))
        self._bound_for(fast_args)
        output = self.output
        pollfd = self._pollfd
        pollfd["fd"], pollfd["events"], pollfd["revents"] = fd, select.POLLIN, 0
        code = self._serve(fd, output.fd(), deadline_ns, pipeline.next_refit_us, output.out.frames_per_datagram,
                           src.max_read, self.io, self._pollfd_bytes, self._timespec, self._peer, *self._args)
        io = self.io.tolist()  # ServeInt: what the loop's wake-ups did (about 10 times a second)
        self.calls += io[ServeInt.READS]
        self.served += io[ServeInt.READS] - (code < ServeCode.DEADLINE)
        rows = 0
        if io[ServeInt.WAKEUPS]:
            rows = io[ServeInt.ROWS]
            self._done(io[ServeInt.LAST_ROWS])
            self.steady.rows_served(rows, io[ServeInt.WAKEUPS], self.last_rows, io[ServeInt.LAST_T_US])
            output.served(rows - io[ServeInt.DROPPED], io[ServeInt.DATAGRAMS], io[ServeInt.BYTES])
        src.served(io, code)  # raises DeviceLost on READ_FAILED
        if code < ServeCode.DEADLINE:  # a wake-up that needs Python, as run_once's after its call
            last = self._after_call(code)
            if last > 0:
                self._done(last)
            return last if last < 0 else rows + last
        if code == ServeCode.SEND_FAILED:
            output.send_failed(io[ServeInt.DROPPED], io[ServeInt.ERRNO])
        return rows

    def _refresh(self) -> None:
        """The input's component brought up to date (a reopen's decoder and descriptor);
        RuntimeError when the caller did not check :meth:`ready`."""
        if not self.source.ready():
            raise RuntimeError("the compiled path's input is not ready (check RowsStep.ready first)")

    def _done(self, n: int) -> None:
        self.last_rows = n
        self._last = (self.steady.fast, self.source.current(), n)

    def _hand_back(self, nb: int) -> int:
        n = self.source.decode(nb)
        self.handed_back += n
        return -n

    def _after_call(self, code: int) -> int:
        """What follows the call of one wake-up (its :class:`RowsCode`): :meth:`run_once`'s return."""
        step = self.step
        n = int(step[_ROWS])
        output = self.output
        t_all, rate_all, temp_all, flags_all = self.source.rows()
        if code == _SENT or code == _UNENCODABLE:
            t_us = t_all[:n]
            self.steady.rows_filtered(n, int(t_us[-1]))
        elif code == _NONE:
            return 0
        elif code == _REFUSED:
            self.steady.rows_refused()
            self.handed_back += n
            return -n
        elif code == _DUE:
            self.resumed += 1
            t_us = t_all[:n]
            self.steady.rows_finish(t_us, rate_all[:n], flags_all[:n], int(step[_FILTERED]))
        else:  # pragma: no cover - the arrays are sized by _bind
            raise RuntimeError(f"rows step: {RowsCode(code).name}")
        self.source.taken(n)
        if code == _SENT and output.send_encoded(n, int(step[_BYTES])) >= 0:
            return n  # the common case: one datagram, no row needed
        fast = self.steady.fast
        # a line search ran (the rows are encoded now), more frames than a datagram, or a
        # sample MAVLink cannot carry (the frames before it are encoded)
        output.send_rows(t_us, fast.out_rate_rad_s[:n], temp_all[:n], fast.out_flags[:n], code != _DUE)
        return n


class SerialRowsStep(RowsStep):
    """:class:`RowsStep` on serial in (``driver``: a ``SerialDriver`` on its compiled decoder)."""

    def __init__(self, driver: Any, pipeline: Any, sink: Any) -> None:
        super().__init__(SerialInput(driver), pipeline, sink)
        self.driver = driver


class RawImuRowsStep(RowsStep):
    """:class:`RowsStep` on MAVLink in (``driver``: a ``MavlinkDriver`` on its compiled
    RAW_IMU parser, listening on UDP)."""

    def __init__(self, driver: Any, pipeline: Any, sink: Any) -> None:
        super().__init__(RawImuInput(driver), pipeline, sink)
        self.driver = driver


def compiled_path(driver: Any, pipeline: Any, sinks: list[Any], method: str) -> RowsStep | None:
    """The compiled path for this run's input ``driver``, or None where the daemon keeps its
    block path: one MAVLink output (``sinks``: the MAVLink sinks, with no CSV, recorder or
    rerun beside them, which read blocks; checked by the caller), ``ms-rate`` (the only
    method with a compiled steady state), the kernels all built or all on the JIT, and an
    input with a compiled decoder component: serial on its compiled decoder, or MAVLink
    RAW_IMU on three axes through the compiled parser (no tap) on a listening UDP link
    (TCP, serial MAVLink, ``udpout:`` as input, a tlog recorder and ``--imus`` keep the
    block path; :meth:`RawImuInput.ready` says per wake-up whether the link qualifies)."""
    if len(sinks) != 1 or method != "ms-rate" or not available():
        return None
    from gyrod.drivers.mavlink_in import MavlinkDriver  # noqa: PLC0415
    from gyrod.drivers.serial_port import SerialDriver  # noqa: PLC0415

    if isinstance(driver, SerialDriver):
        return SerialRowsStep(driver, pipeline, sinks[0])
    if isinstance(driver, MavlinkDriver) and driver.compiled:
        return RawImuRowsStep(driver, pipeline, sinks[0])
    return None


def prepare() -> None:
    """Compile (or load) the fused calls for the types :class:`RowsStep` passes (the
    ahead-of-time build): each decoder component, a steady state on 3 and 1 axes, an encoder."""
    from gyrod.drivers.adxrs300 import StreamDecoder, WireFormat, encode_binary  # noqa: PLC0415
    from gyrod.estimators.ratekf import make_rate_filter  # noqa: PLC0415
    from gyrod.hotpath.active_host import MsRateFastPath  # noqa: PLC0415
    from gyrod.hotpath.mavlink_host import HighresImuEncoder, RawImuParser  # noqa: PLC0415
    from gyrod.mavlink.imu import ImuMessage, ImuSource  # noqa: PLC0415
    from gyrod.ring import RingBuffer  # noqa: PLC0415
    from gyrod.samples import SampleFlag  # noqa: PLC0415

    rng = np.random.default_rng(0)
    window = rng.normal(0.0, 1e-3, 2048)
    for axes in ((0, 1, 2), (0,)):
        dec = StreamDecoder(WireFormat.BINARY, capacity_bytes=256)
        data = b"".join(encode_binary(k, 10_000 * (k + 1), (2048, 2048, 2048), 2048) for k in range(4))
        dec.work[: len(data)] = np.frombuffer(data, np.uint8)
        filters = [make_rate_filter(window, 100.0) for _ in axes]
        fast = MsRateFastPath(axes, int(SampleFlag.NOT_FINITE))
        ring = RingBuffer(64)
        enc = HighresImuEncoder()
        enc.ensure(64)
        fast_args = fast.rows_args(filters, ring, 0, 10_000, False, 64)
        step = np.zeros(N_STEP_INTS, np.int64)
        enc_args = enc.kernel_args(0)
        d_args = (dec.work, dec.state, dec.out_t_us, dec.out_seq, dec.out_rate_rad_s, dec.out_temp_c, dec.out_flags,
                  int(dec.fmt), dec.lo_hi, dec.model, dec.out_counts, dec.counts)
        serial_rows_step(len(data), step, d_args, fast_args, enc_args)
        parser = RawImuParser(ImuSource(ImuMessage.RAW_IMU))
        p_args = parser.rows_args(64)
        raw_imu_rows_step(0, step, p_args, fast_args, enc_args)
        if SERVES:  # a deadline already past: typed and compiled, returns before any I/O
            pollfd = np.zeros(1, POLLFD_DTYPE).view(np.uint8)
            peer = np.zeros(PEER_WORDS, np.int64)
            serial_rows_serve(-1, -1, 0, 0, 1, MAX_READ_BYTES, np.zeros(N_SERVE_INTS, np.int64), pollfd,
                              np.zeros(2, np.int64), peer, step, d_args, fast_args, enc_args)
            raw_imu_rows_serve(-1, -1, 0, 0, 1, MAX_DATAGRAM_BYTES, np.zeros(N_SERVE_INTS, np.int64), pollfd,
                               np.zeros(2, np.int64), peer, step, p_args, fast_args, enc_args)
