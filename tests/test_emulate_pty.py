"""``PtyBoard.wait_for_reader`` (``gyrod emulate --pty --wait-reader``) on a real pseudo-terminal:
it waits while no program has the port open, returns once pyserial opens it, and the frames
written from then on reach the reader whole."""

from __future__ import annotations

import threading
import time

import numpy as np
import serial

from gyrod.drivers.adxrs300 import StreamDecoder, WireFormat
from gyrod.lab.emulate import PtyBoard
from gyrod.samples import SampleBlock


def test_wait_for_reader_returns_once_the_port_is_opened() -> None:
    board = PtyBoard(WireFormat.BINARY)
    try:
        t0 = time.monotonic()
        assert board.wait_for_reader(0.3) is False  # nobody has the port open
        assert time.monotonic() - t0 >= 0.3
        opened: list[serial.Serial] = []
        opener = threading.Timer(0.2, lambda: opened.append(serial.Serial(board.path, 115200, timeout=0.0)))
        opener.start()
        t0 = time.monotonic()
        assert board.wait_for_reader(5.0) is True
        waited = time.monotonic() - t0
        opener.join()
        assert 0.2 <= waited < 2.0
        n = 50
        rate = np.deg2rad(np.linspace(-10.0, 10.0, n * 3).reshape(n, 3))
        board.write_block(SampleBlock.build(np.arange(n) * 10_000, rate, np.full(n, 25.0)))
        port = opened[0]
        data = b""
        deadline = time.monotonic() + 5.0
        while len(data) < board.counters.bytes_written and time.monotonic() < deadline:
            data += port.read(4096)
            time.sleep(0.01)
        port.close()
        assert board.counters.bytes_dropped == 0
        block = StreamDecoder(WireFormat.BINARY).feed(data)
        assert len(block) == n  # every frame written after the open arrives
        np.testing.assert_array_equal(block.seq, np.arange(n))
    finally:
        board.close()
