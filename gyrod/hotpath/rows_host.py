"""The host side of :mod:`gyrod.hotpath.rows_kernel`: the wake-ups until a deadline in one
compiled loop (:meth:`SerialRowsStep.serve`), or one read, one compiled call, one send.

:class:`SerialRowsStep` joins the three hosts the calls work on (the serial driver's
compiled decoder, the pipeline's compiled steady state, the one MAVLink sink's HIGHRES_IMU
encoder) and does what ``Daemon._run_rows`` did with three calls per wake-up: read, decode,
filter, encode, send, then the hosts' bookkeeping (once per loop).  The call's arguments are built once
and reused while every array they hold is still the one in use (a reopen, a refit landing,
a buffer grown: built again), so the Python around the call stays a few attribute reads.
"""

from __future__ import annotations

import select
import sys
import time
from typing import Any

import numpy as np

from gyrod.estimators import jit
from gyrod.hotpath import active_kernel, mavlink_kernel, serial_kernel
from gyrod.hotpath.rows_kernel import (
    N_SERVE_INTS,
    N_STEP_INTS,
    RowsCode,
    ServeCode,
    ServeInt,
    StepInt,
    serial_rows_serve,
    serial_rows_step,
)
from gyrod.hotpath.serial_kernel import CARRY_BYTES, required_capacity

#: bytes read per wake-up at most (a backlog is read over several wake-ups; the arrays the
#: call writes are sized for this, not for the driver's whole read chunk)
MAX_READ_BYTES = 4096

_ROWS = int(StepInt.ROWS)
_FILTERED = int(StepInt.FILTERED)
_BYTES = int(StepInt.BYTES)
_SENT = int(RowsCode.SENT)
_NONE = int(RowsCode.NONE)
_REFUSED = int(RowsCode.REFUSED)
_DUE = int(RowsCode.DUE)
_UNENCODABLE = int(RowsCode.UNENCODABLE)
#: ``struct pollfd`` (int fd; short events; short revents), native byte order
POLLFD_DTYPE = np.dtype([("fd", np.int32), ("events", np.int16), ("revents", np.int16)])
#: where :meth:`SerialRowsStep.serve` can run its loop in compiled code (the C calls it makes,
#: ``__errno_location`` and the clock's id, are Linux's)
SERVES = sys.platform.startswith("linux")
#: the longest wait of :meth:`SerialRowsStep.serve`'s fallback (``run_once``) per call
READ_WAIT_S = 0.05


def available() -> bool:
    """True when the fused call can run here: it and the three kernels it calls all come
    from libraries built ahead of time, or all from numba's JIT (a library holds its own
    compiled copies of the kernels it calls; a JIT kernel cannot call a library's)."""
    if jit.is_compiled_library_kernel(serial_rows_step):
        return True
    callees = (serial_kernel.decode_serial, active_kernel.ms_rate_active, mavlink_kernel.encode_highres_imu_block)
    return not any(jit.is_compiled_library_kernel(k) for k in callees)


class SerialRowsStep:
    """Serial in (``driver``: :class:`gyrod.drivers.serial_port.SerialDriver` on its compiled
    decoder), ``pipeline`` (:class:`gyrod.pipeline.Pipeline`, ``ms-rate``), one MAVLink
    ``sink`` (:class:`gyrod.outputs.mavout.MavlinkSink`) out.  :meth:`serve` until a deadline
    (the daemon's loop), :meth:`run_once` for one wake-up."""

    def __init__(self, driver: Any, pipeline: Any, sink: Any) -> None:
        from gyrod.outputs.mavout import ROWS_TEMP_MASK  # noqa: PLC0415

        self.driver, self.pipeline, self.sink = driver, pipeline, sink
        self.step = np.zeros(N_STEP_INTS, np.int64)
        self._temp_mask = int(ROWS_TEMP_MASK)
        #: rows one read can complete (a reopen's fresh decoder has the same wire format)
        self._capacity = required_capacity(driver.decoder.fmt, CARRY_BYTES, MAX_READ_BYTES) + 1
        self._key: tuple[Any, ...] = ()  # the objects the arguments below were built from
        self._args: tuple[Any, ...] = ()
        self._call: Any = None
        self._serve: Any = None
        self.io = np.zeros(N_SERVE_INTS, np.int64)
        self._pollfd = np.zeros((), POLLFD_DTYPE)  # struct pollfd, in the machine's layout
        self._pollfd_bytes = self._pollfd.reshape(1).view(np.uint8)
        self._timespec = np.zeros(2, np.int64)
        self.calls = 0  #: wake-ups that went through the fused call
        self.handed_back = 0  #: of them, rows the block path took (warm-up, defects, gaps, ...)
        self.resumed = 0  #: calls that stopped at a due line search (Python ran it and went on)
        self.served = 0  #: of them, those :meth:`serve` finished in compiled code (no Python)
        self.last_rows = 0  #: rows of the last wake-up that had any (the decoder's rows 0..last_rows-1)

    def _bind(self, dec: Any, fast_args: tuple[Any, ...], capacity: int) -> None:
        enc = self.sink.rows_encoder
        enc.ensure(capacity)
        args = (self.step, *dec.kernel_args(), *fast_args, *enc.kernel_args(self._temp_mask))
        if jit.is_compiled_library_kernel(serial_rows_step):
            # checked once here (with placeholders for the per-call scalars), called unchecked
            args = serial_rows_step.checked((0, *args))[1:]
            serial_rows_serve.checked((0, 0, 0, 0, 1, 1, self.io, self._pollfd_bytes, self._timespec, *args))
            self._call, self._serve = serial_rows_step.compiled, serial_rows_serve.compiled
        else:
            self._call, self._serve = serial_rows_step, serial_rows_serve
        self._args = args
        self._key = (dec, dec.work, dec.out_t_us, fast_args, enc.out)

    def run_once(self, timeout_s: float) -> int:
        """One wake-up: wait up to ``timeout_s`` for bytes, read them, decode, filter and
        send what they complete.  Returns the rows sent on (> 0), 0 (none), or -n: n rows
        decoded that need the block path (``driver.rows_block(n)``: warm-up, a defect, a
        gap, a model left provisional).  Raises the driver's ``DeviceLost``."""
        drv = self.driver
        nb = drv.read_raw(timeout_s, MAX_READ_BYTES)
        if not nb:
            return 0
        fast_args = self.pipeline.rows_steady_state(self._capacity)
        if fast_args is None:
            return self._hand_back(nb)
        self._bound_for(fast_args)
        self.calls += 1
        n = self._after_call(self._call(nb, *self._args))
        if n > 0:
            self.last_rows = n
        return n

    def serve(self, deadline_ns: int) -> int:
        """The wake-ups until ``deadline_ns`` (``time.monotonic_ns``) in one compiled call
        (:func:`serial_rows_serve`: ``poll``, ``read``, the call and ``send`` in compiled code,
        the GIL released), returning early when a wake-up needs Python; :meth:`run_once`'s
        return contract, for all of them (the rows sent, or -n for the last one's rows that
        need the block path).  Falls back to :meth:`run_once` where the loop cannot run (an
        injected source, no steady state yet, not Linux).  Raises the driver's ``DeviceLost``."""
        drv, pipeline = self.driver, self.pipeline
        fd = drv.raw_fd()
        fast_args = pipeline.rows_steady_state(self._capacity) if fd >= 0 and SERVES else None
        if fast_args is None:
            return self.run_once(max(0.0, min(READ_WAIT_S, (deadline_ns - time.monotonic_ns()) * 1e-9)))
        self._bound_for(fast_args)
        sink = self.sink
        pollfd = self._pollfd
        pollfd["fd"], pollfd["events"], pollfd["revents"] = fd, select.POLLIN, 0
        code = self._serve(fd, sink.socket_fd(), deadline_ns, pipeline.next_refit_us, sink.frames_per_datagram,
                           MAX_READ_BYTES, self.io, self._pollfd_bytes, self._timespec, *self._args)
        io = self.io.tolist()  # ServeInt: what the loop's wake-ups did (about 10 times a second)
        self.calls += io[ServeInt.READS]
        self.served += io[ServeInt.READS] - (code < ServeCode.DEADLINE)
        rows = 0
        if io[ServeInt.WAKEUPS]:
            rows = io[ServeInt.ROWS]
            self.last_rows = io[ServeInt.LAST_ROWS]
            pipeline.rows_served(rows, io[ServeInt.WAKEUPS], self.last_rows, io[ServeInt.LAST_T_US])
            drv.rows_taken_to(io[ServeInt.LAST_SEQ], io[ServeInt.LAST_T_US])
            sink.count_served(rows - io[ServeInt.DROPPED], io[ServeInt.DATAGRAMS], io[ServeInt.BYTES])
        if code < ServeCode.DEADLINE:  # a wake-up that needs Python, as run_once's after its call
            last = self._after_call(code)
            if last > 0:
                self.last_rows = last
            return last if last < 0 else rows + last
        if code == ServeCode.SEND_FAILED:
            sink.count_send_failure(io[ServeInt.DROPPED], io[ServeInt.ERRNO])
        elif code == ServeCode.READ_FAILED:
            drv.read_failed(io[ServeInt.ERRNO])  # raises DeviceLost
        return rows

    def _hand_back(self, nb: int) -> int:
        n = self.driver.decoder.decode_in_place(nb)
        self.handed_back += n
        return -n

    def _bound_for(self, fast_args: tuple[Any, ...]) -> None:
        """The call's arguments built again when an array in them is no longer the one in use."""
        dec = self.driver.decoder
        key = self._key
        if (not key or key[0] is not dec or key[1] is not dec.work or key[2] is not dec.out_t_us
                or key[3] is not fast_args or key[4] is not self.sink.rows_encoder.out):
            self._bind(dec, fast_args, self._capacity)

    def _after_call(self, code: int) -> int:
        """What follows the call of one wake-up (its :class:`RowsCode`): :meth:`run_once`'s return."""
        step = self.step
        n = int(step[_ROWS])
        dec, pipeline, sink = self.driver.decoder, self.pipeline, self.sink
        if code == _SENT or code == _UNENCODABLE:
            t_us = dec.out_t_us[:n]
            pipeline.rows_filtered(n, int(t_us[-1]))
        elif code == _NONE:
            return 0
        elif code == _REFUSED:
            pipeline.rows_refused()
            self.handed_back += n
            return -n
        elif code == _DUE:
            self.resumed += 1
            t_us = dec.out_t_us[:n]
            pipeline.rows_finish(t_us, dec.out_rate_rad_s[:n], dec.out_flags[:n], int(step[_FILTERED]))
        else:  # pragma: no cover - the arrays are sized by _bind
            raise RuntimeError(f"serial_rows_step: {RowsCode(code).name}")
        self.driver.rows_taken(n)
        if code == _SENT and sink.send_encoded(n, int(step[_BYTES])) >= 0:
            return n  # the common case: one datagram, no row needed
        fast = pipeline.fast_path
        rate, flags, temp = fast.out_rate_rad_s[:n], fast.out_flags[:n], dec.out_temp_c[:n]
        if code == _DUE:
            sink.send_rows(t_us, rate, temp, flags)
        else:
            sink.send_encoded_rows(t_us, rate, temp, flags, int(step[_BYTES]))
        return n


def prepare() -> None:
    """Compile (or load) the fused call for the types :class:`SerialRowsStep` passes (the
    ahead-of-time build): a decoder, a steady state on 3 and 1 axes, an encoder."""
    from gyrod.drivers.adxrs300 import encode_binary  # noqa: PLC0415
    from gyrod.estimators.ratekf import make_rate_filter  # noqa: PLC0415
    from gyrod.hotpath.active_host import MsRateFastPath  # noqa: PLC0415
    from gyrod.hotpath.mavlink_host import HighresImuEncoder  # noqa: PLC0415
    from gyrod.hotpath.serial_kernel import CompiledStreamDecoder, WireFormat  # noqa: PLC0415
    from gyrod.ring import RingBuffer  # noqa: PLC0415
    from gyrod.samples import SampleFlag  # noqa: PLC0415

    rng = np.random.default_rng(0)
    window = rng.normal(0.0, 1e-3, 2048)
    for axes in ((0, 1, 2), (0,)):
        dec = CompiledStreamDecoder(WireFormat.BINARY, capacity_bytes=256)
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
        serial_rows_step(len(data), step, *dec.kernel_args(), *fast_args, *enc_args)
        if SERVES:  # a deadline already past: typed and compiled, returns before any I/O
            pollfd = np.zeros(1, POLLFD_DTYPE).view(np.uint8)
            serial_rows_serve(-1, -1, 0, 0, 1, MAX_READ_BYTES, np.zeros(N_SERVE_INTS, np.int64), pollfd,
                              np.zeros(2, np.int64), step, *dec.kernel_args(), *fast_args, *enc_args)
