"""SerialDriver over a real pseudo-terminal, and over an injected byte source."""

from __future__ import annotations

import errno
import gc
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gyrod.drivers.adxrs300 import (
    AdcModel,
    StreamDecoder,
    WireFormat,
    encode_ascii,
    encode_binary,
    encode_binary_many,
)
from gyrod.drivers.serial_port import DeviceLost, SerialDriver
from gyrod.errors import DeviceError, GyrodError
from gyrod.samples import SampleBlock, SampleFlag


def _open_fds() -> set[str]:
    """The process's open descriptors, after collecting garbage that may still hold some."""
    gc.collect()
    return set(os.listdir("/proc/self/fd"))


def _leaked(before: set[str]) -> set[str]:
    """Descriptors open now that were not open at ``before``.

    A subset test, not equality: objects left by earlier tests in the same process (a
    finished thread's socket, a collected file) may close their descriptors while this test
    runs, which is no leak of the driver's.
    """
    return _open_fds() - before


class Pty:
    """A pseudo-terminal pair: the test writes to ``master``, the driver opens ``path``."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        self.path = os.ttyname(self._slave)

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            k = os.write(self.master, view)
            view = view[k:]

    def release_slave(self) -> None:
        """Drop the test's own slave fd, so only the driver holds the device open."""
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1

    def unplug(self) -> None:
        if self.master >= 0:
            os.close(self.master)
            self.master = -1

    def close(self) -> None:
        self.release_slave()
        self.unplug()


@pytest.fixture
def pty() -> Iterator[Pty]:
    p = Pty()
    yield p
    p.close()


def _read_until(drv: SerialDriver, n: int, deadline_s: float = 5.0) -> SampleBlock:
    blocks: list[SampleBlock] = []
    got = 0
    end = time.monotonic() + deadline_s
    while got < n and time.monotonic() < end:
        b = drv.read_block(0.05)
        blocks.append(b)
        got += len(b)
    return SampleBlock.concat(blocks)


def _frames(n: int, start: int = 0) -> tuple[bytes, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    seq = np.arange(start, start + n)
    counts = rng.integers(900, 3200, (n, 3))
    temp = rng.integers(1800, 2300, n)
    return encode_binary_many(seq, seq * 1000, counts, temp), counts, temp


def test_binary_frames_over_a_real_pty(pty: Pty) -> None:
    drv = SerialDriver(pty.path, WireFormat.BINARY, AdcModel())
    drv.open()  # bytes written before the port is opened are lost: open first
    try:
        data, counts, temp = _frames(3000)
        # Write in pieces that straddle frame boundaries, reading as we go (the pty buffer
        # is a few kB, so one huge write would block).
        got: list[SampleBlock] = []
        for k in range(0, len(data), 997):
            pty.write(data[k : k + 997])
            got.append(drv.read_block(0.05))
        got.append(_read_until(drv, 3000 - sum(len(b) for b in got)))
        block = SampleBlock.concat(got)
    finally:
        counters = drv.close()
    assert len(block) == 3000
    np.testing.assert_array_equal(block.seq, np.arange(3000))
    np.testing.assert_array_equal(block.t_us, np.arange(3000) * 1000)
    model = AdcModel()
    np.testing.assert_allclose(block.rate_rad_s, model.counts_to_rate(counts), rtol=0, atol=1e-12)
    expected_temp = 25.0 + (temp * 5.0 / 4096 - 2.5) / 0.0084
    np.testing.assert_allclose(block.temp_c, expected_temp, rtol=0, atol=1e-9)
    assert counters.frames == 3000
    assert counters.junk_bytes == 0 and counters.crc_errors == 0 and counters.seq_gaps == 0
    assert counters.truncated_at_eof == 0


def test_ascii_records_over_a_real_pty(pty: Pty) -> None:
    drv = SerialDriver(pty.path, "ascii")
    drv.open()
    try:
        lines = b"".join(encode_ascii(i, 500 * i, (2048 + i, 2048, 2048 - i), 2048) for i in range(200))
        pty.write(b"\x00garbage" + lines)
        block = _read_until(drv, 200)
    finally:
        counters = drv.close()
    np.testing.assert_array_equal(block.seq, np.arange(200))
    np.testing.assert_array_equal(block.t_us, 500 * np.arange(200))
    assert counters.frames == 200 and counters.junk_bytes == 8 and counters.resyncs == 1


def test_read_block_times_out_with_an_empty_block(pty: Pty) -> None:
    drv = SerialDriver(pty.path)
    drv.open()
    try:
        t0 = time.monotonic()
        block = drv.read_block(0.1)
        waited = time.monotonic() - t0
    finally:
        drv.close()
    assert len(block) == 0
    assert waited >= 0.05  # it did wait for a byte rather than spin


def test_unplug_raises_device_lost_and_leaks_no_fd() -> None:
    before = _open_fds()
    pty = Pty()
    drv = SerialDriver(pty.path)
    drv.open()
    pty.release_slave()
    data, _, _ = _frames(10)
    pty.write(data + data[:7])  # ten frames, then a frame torn by the unplug
    block = _read_until(drv, 10)
    assert len(block) == 10
    pty.unplug()
    with pytest.raises(DeviceLost) as info:
        for _ in range(20):  # the loss shows within a read or two
            drv.read_block(0.05)
    err = info.value
    assert err.port == pty.path and err.reason
    assert isinstance(err, DeviceError) and isinstance(err, GyrodError)
    assert not drv.is_open
    counters = drv.close()  # closing after the loss is harmless
    assert counters.frames == 10 and counters.truncated_at_eof == 1
    assert _leaked(before) == set()


def test_reopen_of_a_vanished_port_is_device_lost_with_enoent(tmp_path: Path) -> None:
    before = _open_fds()
    drv = SerialDriver(str(tmp_path / "ttyGONE"))
    with pytest.raises(DeviceLost) as info:
        drv.open()
    assert info.value.errno == errno.ENOENT
    assert _leaked(before) == set()


def test_read_block_on_a_closed_driver_is_device_lost(pty: Pty) -> None:
    drv = SerialDriver(pty.path)
    with pytest.raises(DeviceLost, match="not open"):
        drv.read_block(0.01)


class FakeSource:
    """An already-open byte source: hands out its bytes in fixed slices."""

    def __init__(self, data: bytes, chunk: int) -> None:
        self._data = data
        self._chunk = chunk
        self.reads: list[int] = []

    @property
    def in_waiting(self) -> int:
        return min(self._chunk, len(self._data))

    def read(self, n: int) -> bytes:
        self.reads.append(n)
        out, self._data = self._data[:n], self._data[n:]
        return out


def test_injected_source_gives_the_same_samples_as_a_decoder() -> None:
    data, _, _ = _frames(500, start=65500)  # crosses the 16-bit sequence wrap
    src = FakeSource(data, chunk=333)
    drv = SerialDriver("fake0", WireFormat.BINARY, source=src)
    drv.open()
    blocks = [drv.read_block(0.0) for _ in range(len(data) // 333 + 2)]
    got = SampleBlock.concat(blocks)
    ref = StreamDecoder().feed(data)
    np.testing.assert_array_equal(got.seq, ref.seq)
    np.testing.assert_array_equal(got.seq, np.arange(65500, 66000))
    np.testing.assert_array_equal(got.rate_rad_s, ref.rate_rad_s)
    np.testing.assert_array_equal(got.flags, ref.flags)
    assert all(n == 333 for n in src.reads[:-2])
    assert drv.counters.frames == 500


class BrokenSource(FakeSource):
    def read(self, n: int) -> bytes:
        raise OSError(errno.EIO, "Input/output error")


def test_injected_source_error_is_device_lost() -> None:
    drv = SerialDriver("fake1", source=BrokenSource(b"", 1))
    with pytest.raises(DeviceLost) as info:
        drv.read_block(0.0)
    assert info.value.errno == errno.EIO


def test_per_axis_models_reach_the_decoder() -> None:
    models = (AdcModel(), AdcModel(sensitivity_v_per_dps=0.010), AdcModel(null_v=2.4))
    frame = encode_binary(0, 0, (2048, 2048, 2048), 2048)
    drv = SerialDriver("fake2", "binary", models, source=FakeSource(frame, 20))
    block = drv.read_block(0.0)
    np.testing.assert_allclose(
        block.rate_rad_s[0],
        [0.0, 0.0, np.deg2rad((2.5 - 2.4) / 0.005)],
        rtol=0,
        atol=1e-12,
    )
    assert block.flags[0] & SampleFlag.TEMP_VALID


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ValueError):
        SerialDriver("x", "morse")
    with pytest.raises(ValueError):
        SerialDriver("x", baud=0)
    with pytest.raises(ValueError):
        SerialDriver("x", adc_models=(AdcModel(), AdcModel()))
