"""pyserial driver for the ADXRS300 sampler board.

:class:`SerialDriver` reads whatever bytes are waiting at each wake-up and decodes them as
one block (:class:`gyrod.drivers.adxrs300.StreamDecoder`).  An unplugged or vanished port
raises :class:`DeviceLost`; this module never retries (the daemon supervisor owns the
reconnect policy: make a new driver, or ``close(); open()``).

Across a ``close(); open()`` (an unplug and replug) the driver keeps its counters and the
continuity of sample numbering: the first frame after the reopen starts a fresh decoder
(so a board that restarted is not taken for a stream of duplicates), and its sequence and
time are unwrapped to the values closest to where the stream left off.  A board that kept
running shows up as a gap (time and sequence jumped forward); one that restarted as time
going back, which the pipeline counts (``time_resets``) and warms up from again.

A board whose clock restarts *without* a reopen (a reset with the USB link up) would
otherwise be starved: the decoder flags every sample OUT_OF_ORDER until its time passes
the old maximum, possibly hours later.  After ``CLOCK_RESTART_RUN`` consecutive samples
whose sequence advanced but whose time did not, the driver starts a fresh decoder
(``clock_restarts``; a partial frame held at that moment is counted as truncated), and
the pipeline re-anchors its time (``time_resets``).

Axes: the board's first frame says which gyros it carries (the decoder's ``axes``); with
``axes=`` the driver uses only those of them (a requested channel the board has not fitted is
logged once and left out; none left is a :class:`~gyrod.errors.DeviceError`).  :attr:`axes` is
known from the first samples on and stays for the life of the driver: the blocks carry only
those axes, and should a later board (after a replug) lack one of them, that axis is NaN and
flagged ``NOT_FINITE`` (a counted defect, logged once).
"""

from __future__ import annotations

import errno
import logging
import os
import select
import stat
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import serial

from gyrod.drivers.adxrs300 import (
    DEFAULT_ADC_MODEL,
    DEFAULT_BAUD,
    DEFAULT_TEMP_MODEL,
    SEQ_MOD,
    TIME_MOD,
    AdcModel,
    DecoderCounters,
    StreamDecoder,
    TempModel,
    WireFormat,
)
from gyrod.drivers.adxrs300.serial_kernel import unwrap_nearest
from gyrod.errors import ConfigError, DeviceError
from gyrod.samples import SampleBlock, SampleFlag, axes_name, check_axes

log = logging.getLogger("gyrod.serial")

#: consecutive time-not-advancing samples (sequence advancing) taken as a clock restart;
#: the pipeline's ``reset_after`` default is the same
CLOCK_RESTART_RUN = 50
_OOO = np.uint32(SampleFlag.OUT_OF_ORDER)
_DUP = np.uint32(SampleFlag.DUPLICATE)


class DeviceLost(DeviceError):
    """The serial device went away (unplugged, port vanished, I/O error) or could not be
    (re)opened.  ``port`` names it, ``reason`` says why in one line, ``errno`` is the OS
    error number when there is one."""

    def __init__(self, port: str, reason: str, errno_: int | None = None, *, was_open: bool = True) -> None:
        self.port = port
        self.reason = reason
        self.errno = errno_
        # a port that never opened was not lost: say what failed instead
        super().__init__(f"{port}: {'device lost' if was_open else 'serial device'}: {reason}")


def check_serial_path(path: str) -> None:
    """ConfigError (exit 2) when ``path`` exists and is not a character device (a regular
    file, a directory): no serial port can be opened there.  A missing path is left to the
    driver (a USB adapter may appear later)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return
    if not stat.S_ISCHR(mode):
        what = "a regular file" if stat.S_ISREG(mode) else "a directory" if stat.S_ISDIR(mode) else "not a device"
        hint = f"; to play a recorded log use --replay {path}" if stat.S_ISREG(mode) else ""
        raise ConfigError(f"port {path} is {what}, not a serial device (e.g. /dev/ttyUSB0){hint}")


class ByteSource(Protocol):
    """Anything already open that the driver can read from (a ``serial.Serial``, a test
    double): ``read(n)`` returns at most ``n`` bytes (``b""`` when nothing came), and
    ``in_waiting`` says how many bytes can be read without blocking."""

    def read(self, n: int) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...


#: most bytes taken per wake-up (about 3,000 binary frames)
READ_CHUNK = 65536


@dataclass(frozen=True)
class CompiledPort:
    """A :class:`SerialDriver`'s port as a compiled caller reads it
    (:meth:`SerialDriver.compiled_port`; :class:`gyrod.compiled_path.rows_host.SerialInput`): the
    compiled ``decoder`` (the caller reads into its work buffer after the held tail and
    decodes there), the port's descriptor ``fd`` (-1: an injected source without one), and
    the driver's side: ``read(space, timeout_s, max_bytes)`` (bytes into ``space``, 0 for
    none; raises :class:`DeviceLost`), ``taken_to(seq, t_us)`` (the caller used rows up to
    that one as they are), ``lost(errno)`` (the caller's own read failed, 0: readable with no
    data; raises :class:`DeviceLost`) and ``finish(block)`` (rows as the block
    :meth:`SerialDriver.read_block` would have given)."""

    decoder: StreamDecoder
    fd: int
    read: Callable[[memoryview, float, int], int]
    taken_to: Callable[[int, int], None]
    lost: Callable[[int], None]
    finish: Callable[[SampleBlock], SampleBlock]


class SerialDriver:
    """The sampler board on a serial port, decoded block by block.

    ``SerialDriver(port_path, wire_format, adc_models, baud)`` opens ``port_path`` with
    pyserial at :meth:`open` (8N1, no flow control).  For tests, pass ``source=`` an
    already-open :class:`ByteSource` instead (``port_path`` is then only a label); the
    driver never closes a source it did not open.  Decoding is one kernel call per read
    (:class:`gyrod.drivers.adxrs300.StreamDecoder`).
    """

    def __init__(
        self,
        port_path: str,
        wire_format: WireFormat | str = WireFormat.BINARY,
        adc_models: AdcModel | Sequence[AdcModel] = DEFAULT_ADC_MODEL,
        baud: int = DEFAULT_BAUD,
        *,
        temp_model: TempModel = DEFAULT_TEMP_MODEL,
        source: ByteSource | None = None,
        axes: tuple[int, ...] | None = None,
    ) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self.want_axes = None if axes is None else check_axes(axes)
        self._axes: tuple[int, ...] | None = None  # learnt from the first frames
        self.port_path = port_path
        self.wire_format = WireFormat(wire_format)
        self.baud = baud
        self._decoder_args = (self.wire_format, adc_models, temp_model)
        self._decoder = StreamDecoder(*self._decoder_args)
        self._totals = DecoderCounters()  # counts of decoders retired at a reopen
        self._last_seq: int | None = None  # newest unwrapped seq / time delivered
        self._last_t: int | None = None
        self._reanchor = False
        self._seq_offset = 0
        self._t_offset = 0
        self.opens = 0
        self.clock_restarts = 0
        self._ooo_run = 0
        self._injected = source
        self._port: serial.Serial | None = None
        self._fd = -1  # the open port's file descriptor (read per wake-up without pyserial's checks)
        self._said_fitted = False
        self._decoder_axes_seen: tuple[int, ...] | None = None  # fitted channels of the decoder last seen

    @property
    def is_open(self) -> bool:
        return self._injected is not None or self._port is not None

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The gyro axes delivered: the board's fitted channels (of the first frame), those of
        ``axes=`` only when given; None before the first frame."""
        return self._axes

    def _learn_axes(self) -> None:
        """Take the axes from the decoder's first frame (once per driver); a later decoder
        (a replug) that reports others is logged once."""
        fitted = self._decoder.axes
        if fitted is None:
            return
        if self._axes is None:
            use = fitted if self.want_axes is None else tuple(a for a in self.want_axes if a in fitted)
            if not use:
                raise DeviceError(f"{self.port_path}: the board has no gyro for axes "
                                  f"{axes_name(self.want_axes or ())} (its fitted channels: {axes_name(fitted)})")
            if self.want_axes is not None and use != self.want_axes:
                log.warning("%s: the board has no gyro for %s (fitted: %s): using %s", self.port_path,
                            axes_name(tuple(a for a in self.want_axes if a not in fitted)), axes_name(fitted),
                            axes_name(use))
            self._axes = use
        elif fitted != self._decoder_axes_seen and not self._said_fitted:
            self._said_fitted = True  # once per driver
            lost = axes_name(tuple(a for a in self._axes if a not in fitted))
            extra = axes_name(tuple(a for a in fitted if a not in self._axes and (self.want_axes is None
                                                                                 or a in self.want_axes)))
            if lost or extra:
                log.warning("%s: the board now fits %s, the stream has %s: %s%s%s (until gyrod restarts)",
                            self.port_path, axes_name(fitted), axes_name(self._axes),
                            f"{lost} counted as not finite" if lost else "", "; " if lost and extra else "",
                            f"{extra} ignored" if extra else "")
        self._decoder_axes_seen = fitted

    @property
    def counters(self) -> DecoderCounters:
        """A copy of the decoder's counts since the driver was made (over reopens)."""
        c = self._totals.copy()
        c.add(self._decoder.counters)
        return c

    def open(self) -> None:
        """Open the port.  Raises :class:`DeviceLost` when it cannot be opened (missing
        device node, stale symlink, permission, busy).  No-op for an injected source or an
        already open port."""
        if self.is_open:
            return
        check_serial_path(self.port_path)
        try:
            self._port = serial.Serial(self.port_path, self.baud, timeout=0.0)
        except OSError as e:  # serial.SerialException is an OSError
            raise DeviceLost(self.port_path, f"cannot open: {e}", _errno_of(e), was_open=self.opens > 0) from e
        self._fd = self._port.fileno()
        self.opens += 1
        if self._last_seq is not None:  # a reopen after samples: fresh decoder, re-anchored
            self._totals.add(self._decoder.finish())
            self._decoder = StreamDecoder(*self._decoder_args)
            self._reanchor = True

    def read_block(self, timeout_s: float) -> SampleBlock:
        """Read what is waiting (or wait up to ``timeout_s`` seconds for at least one
        byte) and return the samples it completes, possibly none.  Raises
        :class:`DeviceLost` if the device went away (the port is then closed)."""
        if self._injected is not None:
            src = self._injected
            try:
                data = src.read(max(src.in_waiting, 1))
            except OSError as e:
                raise DeviceLost(self.port_path, str(e) or type(e).__name__, _errno_of(e)) from e
            return self._continue(self._decoder.feed(data))
        port = self._port
        if port is None:
            raise DeviceLost(self.port_path, "port is not open")
        try:
            data = self._read_fd(port.fileno(), timeout_s)
        except OSError as e:
            self._drop_port()
            raise DeviceLost(self.port_path, str(e) or type(e).__name__, _errno_of(e)) from e
        return self._continue(self._decoder.feed(data))

    # -- the compiled path: one accessor (gyrod.compiled_path.rows_host.SerialInput reads through it) --
    def compiled_port(self) -> CompiledPort | None:
        """The port as a compiled caller reads it (:class:`CompiledPort`), or None while a
        read must go through :meth:`read_block`: the board's axes not
        learnt or not used as they come, or numbering being shifted (a reopen or a clock
        restart being bridged).  Valid until the next reopen (``DeviceLost``) or block."""
        dec = self._decoder
        if (self._axes is None or dec.axes != self._axes or self._reanchor or self._seq_offset or self._t_offset):
            return None
        src = self._injected
        fd = self._fd
        if src is not None:
            fileno = getattr(src, "fileno", None)
            fd = int(fileno()) if callable(fileno) else -1
        return CompiledPort(dec, fd, self._read_into, self._taken_to, self._read_failed, self._continue)

    def _read_into(self, space: memoryview, timeout_s: float, max_bytes: int) -> int:
        """:class:`CompiledPort`'s ``read``: up to ``max_bytes`` into ``space`` (the decoder's
        free space), waiting up to ``timeout_s``; raises :class:`DeviceLost` as :meth:`read_block`."""
        if self._injected is not None:
            src = self._injected
            try:
                data = src.read(min(max(src.in_waiting, 1), len(space), max_bytes))
            except OSError as e:
                raise DeviceLost(self.port_path, str(e) or type(e).__name__, _errno_of(e)) from e
            space[: len(data)] = data
            return len(data)
        fd = self._fd
        if fd < 0:
            raise DeviceLost(self.port_path, "port is not open")
        try:
            ready, _, _ = select.select([fd], [], [], timeout_s)
            if not ready:
                return 0
            got = os.readv(fd, [space[: min(READ_CHUNK, max_bytes)]])
            if not got:
                raise _no_data()
            return got
        except OSError as e:
            self._drop_port()
            raise DeviceLost(self.port_path, str(e) or type(e).__name__, _errno_of(e)) from e

    def _taken_to(self, seq: int, t_us: int) -> None:
        """:class:`CompiledPort`'s ``taken_to``: the numbering :meth:`read_block` keeps advances."""
        self._last_seq, self._last_t = seq, t_us
        self._ooo_run = 0

    def _read_failed(self, err: int) -> None:
        """:class:`CompiledPort`'s ``lost``: raises :class:`DeviceLost` as a failed read does."""
        e = OSError(err, os.strerror(err)) if err else _no_data()
        self._drop_port()
        raise DeviceLost(self.port_path, str(e), _errno_of(e)) from e

    @staticmethod
    def _read_fd(fd: int, timeout_s: float) -> bytes:
        """Everything waiting on the port's file descriptor, waiting up to ``timeout_s`` for
        the first byte.  Straight ``select`` + ``os.read`` (pyserial opened and configured the
        port; its ``read`` costs tens of microseconds of Python per wake-up).  Readable with
        no data is an unplugged device, as pyserial reports it."""
        ready, _, _ = select.select([fd], [], [], timeout_s)
        if not ready:
            return b""
        data = os.read(fd, READ_CHUNK)
        if not data:
            raise _no_data()
        return data

    def _continue(self, block: SampleBlock) -> SampleBlock:
        """Shift a fresh decoder's numbering (after a reopen) to continue the stream's; keep
        only the driver's axes."""
        if not len(block):
            return block
        decoded = self._decoder.axes
        if decoded != self._axes:  # the first frames, a requested subset, or another board
            self._learn_axes()
            assert self._axes is not None
            if decoded != self._axes:
                block = block.with_axes(self._axes)
        if self._reanchor:
            self._reanchor = False
            assert self._last_seq is not None and self._last_t is not None
            self._seq_offset = unwrap_nearest(self._last_seq + 1 - int(block.seq[0]), 0, SEQ_MOD)
            self._t_offset = unwrap_nearest(self._last_t - int(block.t_us[0]), 0, TIME_MOD)
        if self._seq_offset or self._t_offset:
            block = SampleBlock(block.t_us + self._t_offset, block.rate_rad_s, block.temp_c,
                                block.seq + self._seq_offset, block.flags)
        self._last_seq, self._last_t = int(block.seq[-1]), int(block.t_us[-1])
        self._watch_clock(block.flags)
        return block

    def _watch_clock(self, flags: np.ndarray) -> None:
        if not (flags & _OOO).any():  # the common case: time advanced everywhere
            self._ooo_run = 0
            return
        back = (flags & _OOO != 0) & (flags & _DUP == 0)
        self._ooo_run = self._ooo_run + len(flags) if back.all() else int(len(flags) - 1 - np.flatnonzero(~back)[-1])
        if self._ooo_run >= CLOCK_RESTART_RUN:
            self._ooo_run = 0
            self.clock_restarts += 1
            self._totals.add(self._decoder.finish())
            self._decoder = StreamDecoder(*self._decoder_args)
            self._reanchor = True

    def close(self) -> DecoderCounters:
        """Close the port (not an injected source); a partial frame held back is counted as
        ``truncated_at_eof``.  Returns the final counters.  Safe to call twice."""
        self._drop_port()
        return self._decoder.finish()

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        self._fd = -1
        if port is not None:
            try:
                port.close()
            except OSError:  # the device is already gone; the fd is released regardless
                pass
        self._decoder.finish()


def _no_data() -> OSError:
    """Readable with no data: an unplugged device, as pyserial reports it."""
    return OSError(errno.EIO, "device reports readiness to read but returned no data")


def _errno_of(e: OSError) -> int | None:
    if e.errno is not None:
        return e.errno
    # pyserial wraps the OS error: SerialException(errno, msg) or a bare message.
    for arg in e.args:
        if isinstance(arg, int) and arg in errno.errorcode:
            return arg
    return None
