"""The host side of :mod:`gyrod.hotpath.rows_kernel`: one read, one compiled call, one send.

:class:`SerialRowsStep` joins the three hosts the call works on (the serial driver's
compiled decoder, the pipeline's compiled steady state, the one MAVLink sink's HIGHRES_IMU
encoder) and does per wake-up what ``Daemon._run_rows`` did with three calls: read, then the
call, then the sink's send and the hosts' bookkeeping.  The call's arguments are built once
and reused while every array they hold is still the one in use (a reopen, a refit landing,
a buffer grown: built again), so the Python around the call stays a few attribute reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gyrod.estimators import jit
from gyrod.hotpath import active_kernel, mavlink_kernel, serial_kernel
from gyrod.hotpath.rows_kernel import N_STEP_INTS, RowsCode, StepInt, serial_rows_step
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
    ``sink`` (:class:`gyrod.outputs.mavout.MavlinkSink`) out.  :meth:`run_once` per wake-up."""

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
        self.calls = 0  #: wake-ups that went through the fused call
        self.handed_back = 0  #: of them, rows the block path took (warm-up, defects, gaps, ...)
        self.resumed = 0  #: calls that stopped at a due line search (Python ran it and went on)

    def _bind(self, dec: Any, fast_args: tuple[Any, ...], capacity: int) -> None:
        enc = self.sink.rows_encoder
        enc.ensure(capacity)
        enc_args = (self._temp_mask, enc.ids, enc.key, enc.sign_int, enc.link_id, enc.state, enc.out, enc.ends,
                    enc.scratch, enc.w)
        args = (self.step, *dec.kernel_args(), *fast_args, *enc_args)
        kernel = serial_rows_step
        if jit.is_compiled_library_kernel(kernel):
            args = kernel.checked((0, *args))[1:]  # checked once here, called unchecked per wake-up
            self._call = kernel.compiled
        else:
            self._call = kernel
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
        dec = drv.decoder
        capacity = self._capacity
        pipeline = self.pipeline
        fast_args = pipeline.rows_steady_state(capacity)
        if fast_args is None:
            n = dec.decode_in_place(nb)
            self.handed_back += n
            return -n
        key = self._key
        if (not key or key[0] is not dec or key[1] is not dec.work or key[2] is not dec.out_t_us
                or key[3] is not fast_args or key[4] is not self.sink.rows_encoder.out):
            self._bind(dec, fast_args, capacity)
        self.calls += 1
        code = self._call(nb, *self._args)
        step = self.step
        n = int(step[_ROWS])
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
        drv.rows_taken(n)
        if code == _SENT and self.sink.send_encoded(n, int(step[_BYTES])) >= 0:
            return n  # the common case: one datagram, no row needed
        fast = pipeline.fast_path
        rate, flags, temp = fast.out_rate_rad_s[:n], fast.out_flags[:n], dec.out_temp_c[:n]
        if code == _DUE:
            self.sink.send_rows(t_us, rate, temp, flags)
        else:
            self.sink.send_encoded_rows(t_us, rate, temp, flags, int(step[_BYTES]))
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
        serial_rows_step(len(data), step, *dec.kernel_args(), *fast_args, 0, enc.ids, enc.key, enc.sign_int,
                         enc.link_id, enc.state, enc.out, enc.ends, enc.scratch, enc.w)
