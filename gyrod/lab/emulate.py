"""Hardware-in-the-loop emulators: a log played as the sampler board on a pseudo-terminal,
or as a flight controller over MAVLink.  The daemon cannot tell them from hardware.

* :class:`PtyBoard`: creates a pty (raw mode), optionally a stable symlink to its slave,
  and writes each paced block as ADXRS300 sampler frames (binary or ascii), counts
  through the documented ADC model; a board with fewer gyros (``axes``) marks the others
  not fitted, as docs/serial-protocol.md specifies.  Like a real UART, it never blocks on a slow or
  absent reader: bytes the pty cannot take are dropped and counted.
* :class:`MavlinkFlightController`: sends RAW_IMU (gyro in mrad/s, as ArduPilot does)
  and a 1 Hz HEARTBEAT over a pymavlink connection (RAW_IMU has no "not measured": an
  axis the log lacks is sent as 0; run the daemon with ``--axes``).
"""

from __future__ import annotations

import errno
import os
import select
import time
import tty
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300 import (
    DEFAULT_TEMP_MODEL,
    AdcModel,
    TempModel,
    WireFormat,
    encode_ascii,
    encode_binary_many,
)
from gyrod.samples import ALL_AXES, SampleBlock


def raw_imu_fields(block: SampleBlock) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """A block's gyro as ArduPilot's RAW_IMU / SCALED_IMU fields (mrad/s, int16, NaN sent as 0)
    and its temperature (centidegrees, 0 = none)."""
    gyro_mrad = np.clip(np.rint(np.nan_to_num(block.rate_rad_s) * 1e3), -32768, 32767).astype(np.int64)
    temp_cdeg = np.where(np.isfinite(block.temp_c), np.rint(block.temp_c * 100), 0).astype(np.int64)
    return gyro_mrad, temp_cdeg


@dataclass(slots=True)
class EmulatorCounters:
    samples: int = 0
    bytes_written: int = 0
    bytes_dropped: int = 0
    messages: int = 0


def block_to_counts(block: SampleBlock, adc: AdcModel, temp: TempModel) -> tuple[np.ndarray, np.ndarray]:
    """ADC counts (n, 3) and TEMP-pin counts (n,) for a block of rates (rad/s); rates
    beyond the ADC range come out at the rails (as the hardware would saturate), NaN
    as the null, a missing temperature as 25 C."""
    temp_c = np.where(np.isfinite(block.temp_c), block.temp_c, 25.0)
    return adc.rate_to_counts(np.nan_to_num(block.rate_rad_s)), temp.temp_c_to_counts(temp_c)


def encode_block(block: SampleBlock, seq0: int, fmt: WireFormat, adc: AdcModel,
                 temp: TempModel = DEFAULT_TEMP_MODEL, axes: tuple[int, ...] = ALL_AXES) -> bytes:
    """Sampler-board bytes for a block, sequence numbers from ``seq0``, from a board whose
    fitted channels are ``axes`` (the others marked not fitted)."""
    counts, tc = block_to_counts(block, adc, temp)
    seq = np.arange(seq0, seq0 + len(block))
    if fmt is WireFormat.BINARY:
        return encode_binary_many(seq, block.t_us, counts, tc, axes)
    return b"".join(encode_ascii(int(s), int(t), [v if a in axes else None for a, v in enumerate(c.tolist())], int(k))
                    for s, t, c, k in zip(seq, block.t_us, counts, tc, strict=True))


#: seconds :meth:`PtyBoard.wait_for_reader` leaves the reader after its open (pyserial sets the
#: terminal up and flushes its input after the open: bytes written meanwhile would be lost)
READER_SETTLE_S = 0.2


class PtyBoard:
    """A pseudo-terminal that speaks the sampler-board protocol; ``axes`` the gyros fitted
    (the other channels are marked not fitted in every frame)."""

    def __init__(self, fmt: WireFormat = WireFormat.BINARY, adc: AdcModel | None = None,
                 link: str | None = None, axes: tuple[int, ...] = ALL_AXES) -> None:
        self.fmt = fmt
        self.axes = axes
        self.adc = adc or AdcModel()
        self.counters = EmulatorCounters()
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation: bytes pass untouched
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.link = link
        if link:
            tmp = Path(f"{link}.tmp{os.getpid()}")
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.path)
            tmp.replace(link)  # atomic re-point of a stable name
        self._seq = 0

    def write_block(self, block: SampleBlock) -> None:
        data = encode_block(block, self._seq, self.fmt, self.adc, axes=self.axes)
        self._seq += len(block)
        self.counters.samples += len(block)
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master, view)
            except BlockingIOError:
                self.counters.bytes_dropped += len(view)
                return
            except OSError as e:
                if e.errno == errno.EIO:  # no reader on the other side
                    self.counters.bytes_dropped += len(view)
                    return
                raise
            self.counters.bytes_written += n
            view = view[n:]

    def wait_for_reader(self, timeout_s: float | None = None) -> bool:
        """Wait until a program opens the slave (the daemon's open of the port), at most
        ``timeout_s`` seconds (None: no limit); True once it has.  The board gives up its own
        hold of the slave for this: a pty master reports ``POLLHUP`` while no slave is open.
        The slave's raw settings stay with the terminal."""
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1
        poller = select.poll()
        poller.register(self.master, select.POLLHUP)
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while any(ev & select.POLLHUP for _, ev in poller.poll(0)):  # level-triggered: poll can't wait for it to clear
            if deadline is not None and time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        time.sleep(READER_SETTLE_S)  # let the reader finish configuring (and flushing) the port
        return True

    def drain_echo(self) -> None:
        """Discard anything the daemon wrote to the port (the board ignores input)."""
        try:
            while os.read(self.master, 4096):
                pass
        except (BlockingIOError, OSError):
            return

    def close(self) -> None:
        for fd in (self.master, self._slave):
            if fd < 0:
                continue
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link and Path(self.link).is_symlink() and os.readlink(self.link) == self.path:
            Path(self.link).unlink()


class MavlinkFlightController:
    """RAW_IMU (mrad/s, mG, mgauss) and a 1 Hz HEARTBEAT, like an ArduPilot autopilot."""

    def __init__(self, url: str, system_id: int = 1, component_id: int = 1) -> None:
        from gyrod.mavlink import dialect as mav  # noqa: PLC0415

        self._mav = mav
        self.conn = mav.open_connection(url, source_system=system_id, source_component=component_id)
        self.counters = EmulatorCounters()
        self._next_hb = 0.0

    def _heartbeat_if_due(self) -> None:
        """A flight controller's HEARTBEAT at 1 Hz (wall clock: the emulator paces a link)."""
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.conn.mav.heartbeat_send(int(self._mav.MavType.QUADROTOR), int(self._mav.MavAutopilot.ARDUPILOTMEGA),
                                         0, 0, int(self._mav.MavState.ACTIVE))

    def write_block(self, block: SampleBlock) -> None:
        m = self.conn.mav
        self._heartbeat_if_due()
        gyro_mrad, temp_cdeg = raw_imu_fields(block)
        for t, g, tc in zip(block.t_us.tolist(), gyro_mrad.tolist(), temp_cdeg.tolist(), strict=True):
            m.raw_imu_send(t, 0, 0, 1000, g[0], g[1], g[2], 0, 0, 0, 0, tc)
        self.counters.samples += len(block)
        self.counters.messages += len(block)

    def write_instances(self, blocks: list[SampleBlock], instances: tuple[int, ...]) -> None:
        """Several IMU instances as ArduPilot streams them, in time order: instance 0 as
        RAW_IMU (``time_usec``), 1 and 2 as SCALED_IMU2 / SCALED_IMU3 (``time_boot_ms``), gyro
        in mrad/s."""
        m = self.conn.mav
        self._heartbeat_if_due()
        rows: list[tuple[int, int, list[int], int]] = []
        for inst, block in zip(instances, blocks, strict=True):
            gm, tcd = raw_imu_fields(block)
            rows += [(t, inst, gg, c) for t, gg, c in zip(block.t_us.tolist(), gm.tolist(), tcd.tolist(), strict=True)]
        rows.sort(key=lambda r: (r[0], r[1]))
        for t, inst, g, c in rows:
            if inst == 0:
                m.raw_imu_send(t, 0, 0, 1000, g[0], g[1], g[2], 0, 0, 0, 0, c)
            elif inst in (1, 2):
                send = m.scaled_imu2_send if inst == 1 else m.scaled_imu3_send
                send(t // 1000, 0, 0, 1000, g[0], g[1], g[2], 0, 0, 0, c)
        self.counters.samples += len(rows)
        self.counters.messages += len(rows)

    def close(self) -> None:
        self.conn.close()


def play(blocks: Iterator[SampleBlock], target: PtyBoard | MavlinkFlightController,
         max_samples: int | None = None) -> int:
    """Write paced blocks to ``target`` until the log (or ``max_samples``) ends."""
    sent = 0
    for block in blocks:
        if max_samples is not None and sent + len(block) > max_samples:
            block = block.slice(0, max_samples - sent)
        target.write_block(block)
        if isinstance(target, PtyBoard):
            target.drain_echo()
        sent += len(block)
        if max_samples is not None and sent >= max_samples:
            break
    return sent
