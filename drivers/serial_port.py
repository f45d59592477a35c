"""pyserial driver for the ADXRS300 sampler board.

:class:`SerialDriver` reads whatever bytes are waiting at each wake-up and decodes them as
one block (:class:`gyrod.drivers.adxrs300.StreamDecoder`).  An unplugged or vanished port
raises :class:`DeviceLost`; this module never retries (the daemon supervisor owns the
reconnect policy: make a new driver, or ``close(); open()``).
"""

from __future__ import annotations

import errno
from collections.abc import Sequence
from typing import Protocol

import serial

from gyrod.drivers.adxrs300 import (
    DEFAULT_ADC_MODEL,
    DEFAULT_BAUD,
    DEFAULT_TEMP_MODEL,
    AdcModel,
    DecoderCounters,
    StreamDecoder,
    TempModel,
    WireFormat,
)
from gyrod.errors import DeviceError
from gyrod.samples import SampleBlock


class DeviceLost(DeviceError):
    """The serial device went away (unplugged, port vanished, I/O error) or could not be
    (re)opened.  ``port`` names it, ``reason`` says why in one line, ``errno`` is the OS
    error number when there is one."""

    def __init__(self, port: str, reason: str, errno_: int | None = None) -> None:
        self.port = port
        self.reason = reason
        self.errno = errno_
        super().__init__(f"{port}: device lost: {reason}")


class ByteSource(Protocol):
    """Anything already open that the driver can read from (a ``serial.Serial``, a test
    double): ``read(n)`` returns at most ``n`` bytes (``b""`` when nothing came), and
    ``in_waiting`` says how many bytes can be read without blocking."""

    def read(self, n: int) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...


class SerialDriver:
    """The sampler board on a serial port, decoded block by block.

    ``SerialDriver(port_path, wire_format, adc_models, baud)`` opens ``port_path`` with
    pyserial at :meth:`open` (8N1, no flow control).  For tests, pass ``source=`` an
    already-open :class:`ByteSource` instead (``port_path`` is then only a label); the
    driver never closes a source it did not open.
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
    ) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self.port_path = port_path
        self.wire_format = WireFormat(wire_format)
        self.baud = baud
        self._decoder = StreamDecoder(self.wire_format, adc_models, temp_model)
        self._injected = source
        self._port: serial.Serial | None = None
        self._timeout_s: float | None = None

    @property
    def is_open(self) -> bool:
        return self._injected is not None or self._port is not None

    @property
    def counters(self) -> DecoderCounters:
        """A copy of the decoder's counts since the driver was made."""
        return self._decoder.counters

    def open(self) -> None:
        """Open the port.  Raises :class:`DeviceLost` when it cannot be opened (missing
        device node, stale symlink, permission, busy).  No-op for an injected source or an
        already open port."""
        if self.is_open:
            return
        try:
            self._port = serial.Serial(self.port_path, self.baud, timeout=0.0)
        except OSError as e:  # serial.SerialException is an OSError
            raise DeviceLost(self.port_path, f"cannot open: {e}", _errno_of(e)) from e
        self._timeout_s = 0.0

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
            return self._decoder.feed(data)
        port = self._port
        if port is None:
            raise DeviceLost(self.port_path, "port is not open")
        try:
            if self._timeout_s != timeout_s:
                port.timeout = timeout_s
                self._timeout_s = timeout_s
            data = port.read(max(port.in_waiting, 1))
            if data:
                waiting = port.in_waiting  # what arrived meanwhile: same wake-up
                if waiting:
                    data += port.read(waiting)
        except OSError as e:
            self._drop_port()
            raise DeviceLost(self.port_path, str(e) or type(e).__name__, _errno_of(e)) from e
        return self._decoder.feed(data)

    def close(self) -> DecoderCounters:
        """Close the port (not an injected source); a partial frame held back is counted as
        ``truncated_at_eof``.  Returns the final counters.  Safe to call twice."""
        self._drop_port()
        return self._decoder.finish()

    def _drop_port(self) -> None:
        port, self._port = self._port, None
        self._timeout_s = None
        if port is not None:
            try:
                port.close()
            except OSError:  # the device is already gone; the fd is released regardless
                pass
        self._decoder.finish()


def _errno_of(e: OSError) -> int | None:
    if e.errno is not None:
        return e.errno
    # pyserial wraps the OS error: SerialException(errno, msg) or a bare message.
    for arg in e.args:
        if isinstance(arg, int) and arg in errno.errorcode:
            return arg
    return None
