"""The fused call of the rows path (gyrod.compiled_path.rows_kernel: decode, filter, encode in one
compiled call) against the three calls it replaces, byte for byte on the wire.

Two identical set-ups read the same ADXRS300 byte stream, cut into the same random chunks
(refits in line, so they land at the same sample in both):
the reference runs the rows path as three calls (the decoder component's read and decode,
``Pipeline.steady_state.process_rows``, the encoder component's encode and send; the block path for what
the steady state refuses), the other :meth:`SerialRowsStep.run_once`.  The stream has a warm-up, turns,
an 8 Hz line, knocks, saturation, garbage bytes, a torn frame, lost frames (gaps) and a
repeated frame (out of order), so the fused call hands rows back (REFUSED), stops at due line
searches (DUE) and sends (SENT).  Both outputs go to real UDP sockets on 127.0.0.1; every
datagram must be equal, and so must every counter."""

from __future__ import annotations

import socket
from dataclasses import asdict
from typing import Any

import numpy as np
import pytest

from gyrod.compiled_path import rows_host
from gyrod.compiled_path.rows_host import HighresOutput, SerialInput, SerialRowsStep
from gyrod.drivers.adxrs300 import AdcModel, encode_binary_many
from gyrod.drivers.serial_port import SerialDriver
from gyrod.outputs.mavout import MavlinkSink
from gyrod.pipeline import Pipeline, PipelineSettings

RATE_HZ = 200
RAD = np.pi / 180.0


class ChunkSource:
    """A byte source (the driver's ``ByteSource``) that gives ``data`` in the given chunks:
    ``in_waiting`` is what is left of the current chunk, ``read`` takes from it."""

    def __init__(self, data: bytes, cuts: np.ndarray) -> None:
        self.data = data
        self.ends = [*cuts.tolist(), len(data)]
        self.pos = 0
        self.k = 0

    @property
    def done(self) -> bool:
        return self.pos >= len(self.data)

    @property
    def in_waiting(self) -> int:
        while self.k < len(self.ends) and self.ends[self.k] <= self.pos:
            self.k += 1
        return 0 if self.k == len(self.ends) else self.ends[self.k] - self.pos

    def read(self, n: int) -> bytes:
        got = self.data[self.pos : self.pos + min(n, self.in_waiting)]
        self.pos += len(got)
        return got


def stream(seconds: float, seed: int) -> bytes:
    """Binary frames at RATE_HZ: noise and a bias, turns, an 8 Hz line, knocks and a stretch
    at the rail; then garbage, a torn frame, lost frames and a repeated frame spliced in."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE_HZ)
    t_s = np.arange(n) / RATE_HZ
    rate = rng.normal(0.0, 0.3 * RAD, (n, 3)) + np.array([0.4, -0.2, 0.1]) * RAD
    rate[(t_s > 40) & (t_s < 46)] += 20.0 * RAD
    line = (t_s > 55) & (t_s < 85)
    rate[line] += 2.0 * RAD * np.sin(2 * np.pi * 8.0 * t_s[line])[:, None]
    for k0 in (90.0, 100.0):
        i = int(k0 * RATE_HZ)
        rate[i : i + 5, 0] += 60.0 * RAD
    rate[int(105 * RATE_HZ) : int(105 * RATE_HZ) + 3, 1] = 400.0 * RAD  # beyond the 300 deg/s range
    counts = AdcModel().rate_to_counts(rate)
    seq = np.arange(n)
    t_us = 1_000_000 + (seq * 1_000_000) // RATE_HZ
    frames = [encode_binary_many(seq[i : i + 1], t_us[i : i + 1], counts[i : i + 1], [2048]) for i in range(n)]
    for i in (int(95 * RATE_HZ), int(110 * RATE_HZ)):
        frames[i] = b""  # a lost frame: a gap of one sample
    frames[int(112 * RATE_HZ)] += frames[int(112 * RATE_HZ) - 1]  # the previous frame again: out of order
    frames[int(50 * RATE_HZ)] = b"\x00\xff garbage \x13" + frames[int(50 * RATE_HZ)]
    frames[int(70 * RATE_HZ)] = frames[int(70 * RATE_HZ)][:7]  # torn: a CRC error, then resync
    return b"".join(frames)


def random_cuts(data: bytes, seed: int) -> np.ndarray:
    """Where to cut ``data`` into chunks of 1-399 bytes (seeded)."""
    rng = np.random.default_rng(seed)
    cuts = np.cumsum(rng.integers(1, 400, len(data) // 150))
    return cuts[cuts < len(data)]


class Setup:
    def __init__(self, data: bytes, cuts: np.ndarray) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.setblocking(False)
        self.src = ChunkSource(data, cuts)
        self.drv = SerialDriver("fake", source=self.src)
        self.pipeline = Pipeline(PipelineSettings(method="ms-rate", warmup_s=20.0, refit_s=30.0, refit_window=2048,
                                                  refit_in_thread=False))  # refits at fixed samples
        self.sink = MavlinkSink(f"udpout:127.0.0.1:{self.rx.getsockname()[1]}")
        self.datagrams: list[bytes] = []

    def drain(self) -> None:
        while True:
            try:
                self.datagrams.append(self.rx.recv(65536))
            except BlockingIOError:
                return

    def block_path(self, block: Any) -> None:
        if self.pipeline.axes is None and self.drv.axes is not None:
            self.pipeline.set_axes(self.drv.axes)
        out = self.pipeline.process(block)
        if out is not None and len(out):
            self.sink.send_samples(out.t_us, out.rate_rad_s, out.temp_c, out.flags)

    def rows_ready(self) -> bool:
        return (self.pipeline.axes is not None and self.pipeline.steady_state.fast is not None
                and self.drv.compiled_port() is not None)

    def close(self) -> None:
        self.drain()
        self.sink.close()
        self.rx.close()


def run_reference(s: Setup) -> None:
    """The rows path with three calls (the components' Python side: read and decode,
    ``Pipeline.steady_state.process_rows``, encode and send)."""
    src, out = SerialInput(s.drv), HighresOutput(s.sink)
    while not s.src.done:
        if s.rows_ready() and src.ready():
            nb = src.read(0.0)
            n = src.decode(nb) if nb else 0
            if n:
                t_all, r_all, tc_all, f_all = src.rows()
                t, r, f = t_all[:n], r_all[:n], f_all[:n]
                if s.pipeline.steady_state.process_rows(t, r, f):
                    src.taken(n)
                    fast = s.pipeline.steady_state.fast
                    out.send_rows(t, fast.out_rate_rad_s[:n], tc_all[:n], fast.out_flags[:n], False)
                else:
                    s.block_path(src.rows_block(n))
        else:
            s.block_path(s.drv.read_block(0.0))
        s.drain()


def run_fused(s: Setup) -> SerialRowsStep:
    step = SerialRowsStep(s.drv, s.pipeline, s.sink)
    while not s.src.done:
        if s.rows_ready():
            n = step.run_once(0.0)
            if n < 0:
                s.block_path(step.rows_block(-n))
        else:
            s.block_path(s.drv.read_block(0.0))
        s.drain()
    return step


@pytest.mark.skipif(not rows_host.available(), reason="the fused call's library is not built beside built callees")
@pytest.mark.parametrize("seed", [3, 11])
def test_fused_call_sends_the_same_datagrams_and_counts_as_the_three_calls(seed: int) -> None:
    data = stream(200.0, seed)
    cuts = random_cuts(data, seed)
    ref, fused = Setup(data, cuts), Setup(data, cuts)
    try:
        run_reference(ref)
        step = run_fused(fused)
    finally:
        ref.close()
        fused.close()
    assert len(ref.datagrams) > 0.7 * 200.0 * RATE_HZ  # most samples out, after the warm-up
    assert len(fused.datagrams) == len(ref.datagrams)
    first_diff = next((i for i, (a, b) in enumerate(zip(ref.datagrams, fused.datagrams, strict=True)) if a != b), None)
    assert first_diff is None, f"datagram {first_diff} differs"
    assert asdict(fused.pipeline.counters) == asdict(ref.pipeline.counters)
    assert fused.drv.counters == ref.drv.counters and ref.drv.counters.crc_errors >= 1
    assert asdict(fused.sink.counters) == asdict(ref.sink.counters)
    c = ref.pipeline.counters
    assert c.gaps >= 2 and c.out_of_order + c.duplicates >= 1 and c.saturated >= 3  # the defects arrived
    assert c.refits >= 2  # models replaced under the fused call's bound arguments
    # every branch of the fused call ran: sent, handed back, stopped at a due line search
    assert step.calls > 1000 and step.handed_back > 0 and step.resumed > 0
    fast = fused.pipeline.steady_state.fast
    np.testing.assert_array_equal(fast.ints, ref.pipeline.steady_state.fast.ints)
    np.testing.assert_array_equal(fast.lines, ref.pipeline.steady_state.fast.lines)


def test_the_fused_call_reads_at_most_its_capacity() -> None:
    """A backlog larger than one read is taken over several wake-ups, never past the arrays."""
    data = stream(120.0, 5)
    s = Setup(data, np.array([200, len(data) - 1]))  # a few frames first: the board's axes are known
    try:
        assert len(s.drv.read_block(0.0)) > 0
        src = SerialInput(s.drv)
        assert src.ready() and src.read(0.0) == rows_host.MAX_READ_BYTES
    finally:
        s.close()


def _daemon_highres(data: bytes, n_outputs: int) -> tuple[list[list[tuple[int, ...]]], Any]:
    """A daemon in this process on a real pty with ``n_outputs`` MAVLink outputs (real UDP
    sockets on 127.0.0.1), fed ``data``; per output, the HIGHRES_IMU (time_usec and the gyro
    fields as float32 bit patterns) in the order received."""
    import os
    import threading
    import time
    import tty

    from pymavlink.dialects.v20 import common as mav

    from gyrod.config import build_config
    from gyrod.daemon import Daemon

    rxs = []
    for _ in range(n_outputs):
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        rx.bind(("127.0.0.1", 0))
        rx.setblocking(False)
        rxs.append(rx)
    master, slave = os.openpty()
    tty.setraw(slave)
    cfg = build_config({}, {"port": os.ttyname(slave), "warmup_s": 20.0, "status": "off", "refit_s": 1e6,
                            "out": tuple(f"udpout:127.0.0.1:{rx.getsockname()[1]}" for rx in rxs)})
    d = Daemon(cfg)
    d.open_endpoints()
    got: list[list[tuple[int, ...]]] = [[] for _ in rxs]
    parsers = [mav.MAVLink(None) for _ in rxs]

    def drain() -> None:
        for k, rx in enumerate(rxs):
            while True:
                try:
                    dgram = rx.recv(65536)
                except BlockingIOError:
                    break
                for m in parsers[k].parse_buffer(dgram) or []:
                    if m.get_type() == "HIGHRES_IMU":
                        gyro = np.array([m.xgyro, m.ygyro, m.zgyro], np.float32).view(np.uint32)
                        got[k].append((int(m.time_usec), *map(int, gyro)))

    def feed() -> None:
        for a in range(0, len(data), 240):  # 10 frames at a time, a little faster than real time
            os.write(master, data[a : a + 240])
            time.sleep(0.004)
            drain()
        deadline = time.monotonic() + 60.0  # then until the daemon has taken every sample
        seen = -1
        while time.monotonic() < deadline and d.pipeline.counters.samples_in != seen:
            seen = d.pipeline.counters.samples_in
            time.sleep(0.5)
        d.stop_requested = True

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        d.run()
    finally:
        writer.join()
        d.close()
        os.close(master)
        os.close(slave)
    drain()
    for rx in rxs:
        rx.close()
    return got, d


@pytest.mark.skipif(not rows_host.available(), reason="the fused call's library is not built beside built callees")
def test_daemon_with_one_output_fused_and_two_outputs_three_calls_send_the_same() -> None:
    """End to end in the daemon: one MAVLink output runs the compiled path, two the block
    path; every output gets the same HIGHRES_IMU values."""
    data = stream(120.0, 7)
    one, d1 = _daemon_highres(data, 1)
    two, d2 = _daemon_highres(data, 2)
    assert d1._rows_step is not None and d1._rows_step.calls > 1000
    assert d1._rows_step.served > 0.9 * d1._rows_step.calls  # most wake-ups inside the compiled loop
    assert d2._rows_step is None  # two outputs: the block path
    assert len(one[0]) > 0.7 * 120.0 * RATE_HZ
    assert d1.pipeline.counters.samples_in == d2.pipeline.counters.samples_in
    assert one[0] == two[0] == two[1]
