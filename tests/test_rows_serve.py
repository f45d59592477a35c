"""The compiled loop of the rows path (gyrod.compiled_path.rows_kernel.serial_rows_serve: poll, read,
decode, filter, encode and send in compiled code until a deadline) against one fused call per
wake-up (SerialRowsStep.run_once, itself checked against the three calls in test_rows_step).

Byte for byte: the same stream, cut into the same chunks, goes to both.  The reference reads the
chunks from an in-process source; the loop reads them from a real pipe, written one chunk at a
time and only once the last was read (a pipe write of up to PIPE_BUF bytes arrives whole), so
both see the same reads and the refits (in line) land at the same samples.  The rest runs on a
real pty and real UDP sockets on 127.0.0.1: the deadline, a signal, a refused peer, an unplugged
device, the GIL released while the loop waits."""

from __future__ import annotations

import fcntl
import os
import select
import signal
import socket
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import asdict

import numpy as np
import pytest
from test_rows_step import RATE_HZ, Setup, random_cuts, run_fused, stream

from gyrod.compiled_path import rows_host
from gyrod.compiled_path.rows_host import SerialRowsStep
from gyrod.drivers.adxrs300 import AdcModel, encode_binary_many
from gyrod.drivers.serial_port import DeviceLost, SerialDriver
from gyrod.outputs.mavout import MavlinkSink
from gyrod.pipeline import Pipeline, PipelineSettings

pytestmark = [
    pytest.mark.skipif(not rows_host.available(), reason="the fused call's library is not built beside built callees"),
    pytest.mark.skipif(not rows_host.SERVES, reason="the compiled loop's C calls are Linux's"),
]


def _waiting(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


class PipeSource:
    """The driver's byte source on the read end of a pipe: ``fileno()`` (so the compiled loop
    reads it itself), ``in_waiting`` and ``read`` (the block path's reads)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    @property
    def in_waiting(self) -> int:
        return _waiting(self.fd)

    def read(self, n: int) -> bytes:
        ready, _, _ = select.select([self.fd], [], [], 0.2)
        return os.read(self.fd, n) if ready else b""


def serve_until(s: Setup, step: SerialRowsStep, finished: Callable[[], bool], wait_ns: int) -> None:
    """``run_fused``'s loop with :meth:`SerialRowsStep.serve` (deadlines ``wait_ns`` ahead)."""
    while not finished():
        if s.rows_ready():
            n = step.serve(time.monotonic_ns() + wait_ns)
            if n < 0:
                s.block_path(step.rows_block(-n))
        else:
            s.block_path(s.drv.read_block(0.0))
        s.drain()


def run_served(s: Setup, data: bytes, cuts: np.ndarray) -> SerialRowsStep:
    """``s`` reads ``data`` from a pipe, cut at ``cuts``, with :meth:`SerialRowsStep.serve`
    where the rows path applies (the block path elsewhere, as in ``run_fused``)."""
    r, w = os.pipe()
    s.drv = SerialDriver("pipe", source=PipeSource(r))
    step = SerialRowsStep(s.drv, s.pipeline, s.sink)
    done = threading.Event()
    failed: list[BaseException] = []

    def write() -> None:
        try:
            for a, b in zip([0, *cuts.tolist()], [*cuts.tolist(), len(data)], strict=True):
                os.write(w, data[a:b])  # at most PIPE_BUF bytes: it arrives whole
                while _waiting(r):  # the next chunk only once this one was read
                    time.sleep(0.0002)
        except BaseException as e:  # noqa: BLE001 - handed to the test thread, which raises it
            failed.append(e)
        finally:
            done.set()

    writer = threading.Thread(target=write)
    writer.start()
    try:
        serve_until(s, step, lambda: done.is_set() and not _waiting(r), 30_000_000)
    finally:
        writer.join()
        os.close(r)
        os.close(w)
    assert not failed, failed
    return step


@pytest.mark.parametrize("seed", [3, 11])
def test_the_compiled_loop_sends_what_one_call_per_wake_up_sends(seed: int) -> None:
    data = stream(200.0, seed)
    cuts = random_cuts(data, seed)
    ref, served = Setup(data, cuts), Setup(data, cuts)
    try:
        one = run_fused(ref)
        step = run_served(served, data, cuts)
    finally:
        ref.close()
        served.close()
    assert len(ref.datagrams) > 0.7 * 200.0 * RATE_HZ
    assert len(served.datagrams) == len(ref.datagrams)
    first_diff = next((i for i, (a, b) in enumerate(zip(ref.datagrams, served.datagrams, strict=True)) if a != b),
                      None)
    assert first_diff is None, f"datagram {first_diff} differs"
    assert asdict(served.pipeline.counters) == asdict(ref.pipeline.counters)
    assert served.drv.counters == ref.drv.counters
    assert asdict(served.sink.counters) == asdict(ref.sink.counters)
    assert ref.pipeline.counters.refits >= 2
    np.testing.assert_array_equal(served.pipeline.steady_state.fast.ints, ref.pipeline.steady_state.fast.ints)
    # most wake-ups finished in compiled code; the others took every Python branch
    assert step.served > 0.8 * one.calls and step.handed_back > 0 and step.resumed > 0
    assert step.calls == one.calls


# -- on a real pty -----------------------------------------------------------------------------
def _frames(seconds: float, t0_s: float = 0.0) -> bytes:
    rng = np.random.default_rng(int(t0_s) + 1)
    n = int(seconds * RATE_HZ)
    seq = np.arange(n) + int(t0_s * RATE_HZ)
    t_us = 1_000_000 + (seq * 1_000_000) // RATE_HZ
    counts = AdcModel().rate_to_counts(rng.normal(0.0, 0.005, (n, 3)))
    return b"".join(encode_binary_many(seq[i : i + 1], t_us[i : i + 1], counts[i : i + 1], [2048]) for i in range(n))


class Pty:
    """A warmed-up rows path on a real pty: driver, pipeline (``ms-rate``, ACTIVE), one
    MAVLink sink to ``peer`` (a bound UDP socket on 127.0.0.1, or a port nobody listens on)."""

    def __init__(self, listen: bool = True) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.setblocking(False)
        port = self.rx.getsockname()[1]
        if not listen:
            self.rx.close()  # the port is free again: sends to it are refused (ICMP port unreachable)
        self.drv = SerialDriver(os.ttyname(self.slave))
        self.drv.open()
        self.pipeline = Pipeline(PipelineSettings(method="ms-rate", warmup_s=20.0, refit_s=1e6,
                                                  refit_in_thread=False))
        self.sink = MavlinkSink(f"udpout:127.0.0.1:{port}")
        self.step = SerialRowsStep(self.drv, self.pipeline, self.sink)
        warm = _frames(25.0)
        writer = threading.Thread(target=lambda: os.write(self.master, warm))
        writer.start()
        deadline = time.monotonic() + 30.0
        while (writer.is_alive() or not self.ready()) and time.monotonic() < deadline:
            self.once()
        writer.join()
        assert self.ready(), "the warm-up did not end"
        while self.once() != 0:  # the rest of the warm-up's bytes
            pass

    def ready(self) -> bool:
        return self.pipeline.steady_state.fast is not None and self.drv.compiled_port() is not None

    def once(self) -> int:
        if not self.ready():
            block = self.drv.read_block(0.05)
            if self.pipeline.axes is None and self.drv.axes is not None:
                self.pipeline.set_axes(self.drv.axes)
            self.pipeline.process(block)
            return len(block)
        n = self.step.serve(time.monotonic_ns() + 50_000_000)
        if n < 0:
            self.pipeline.process(self.step.rows_block(-n))
        return n

    def close(self) -> None:
        self.sink.close()
        self.drv.close()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.rx.close()


@pytest.fixture
def pty_path():  # type: ignore[no-untyped-def]
    p = Pty()
    yield p
    p.close()


def test_with_no_input_it_returns_at_its_deadline_and_lets_other_threads_run(pty_path: Pty) -> None:
    spins = [0]
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            spins[0] += 1

    th = threading.Thread(target=spin)
    th.start()
    try:
        t0 = time.monotonic_ns()
        n = pty_path.step.serve(t0 + 300_000_000)
        dt_s = (time.monotonic_ns() - t0) * 1e-9
        before = spins[0]
        time.sleep(0.05)
        per_50ms = spins[0] - before  # what the thread does in 50 ms while this one sleeps
    finally:
        stop.set()
        th.join()
    assert n == 0
    assert 0.3 <= dt_s < 0.45
    # the GIL was released while the loop waited: the other thread ran most of those 300 ms
    assert before > 2 * per_50ms


def test_a_signal_ends_the_wait_at_once(pty_path: Pty) -> None:
    got: list[int] = []
    old = signal.signal(signal.SIGALRM, lambda signum, frame: got.append(signum))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        t0 = time.monotonic()
        n = pty_path.step.serve(time.monotonic_ns() + 5_000_000_000)
        dt_s = time.monotonic() - t0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)
    assert n == 0 and got == [signal.SIGALRM]  # the handler ran as soon as the call returned
    assert dt_s < 1.0


def test_it_serves_a_live_stream_and_counts_like_the_sink(pty_path: Pty) -> None:
    p = pty_path
    while True:  # what the warm-up sent
        try:
            p.rx.recv(65536)
        except BlockingIOError:
            break
    before = asdict(p.sink.counters)
    sent0, in0 = p.step.served, p.pipeline.counters.samples_in
    data = _frames(2.0, t0_s=25.0)
    writer = threading.Thread(target=lambda: [os.write(p.master, data[a : a + 24]) or time.sleep(0.001)
                                              for a in range(0, len(data), 24)])
    writer.start()
    total = 0
    deadline = time.monotonic() + 10.0
    while p.pipeline.counters.samples_in - in0 < 2 * RATE_HZ and time.monotonic() < deadline:
        n = p.step.serve(time.monotonic_ns() + 100_000_000)
        assert n >= 0
        total += n
    writer.join()
    got: list[bytes] = []
    while True:
        try:
            got.append(p.rx.recv(65536))
        except BlockingIOError:
            break
    after = asdict(p.sink.counters)
    assert total == 2 * RATE_HZ == p.pipeline.counters.samples_in - in0
    assert p.step.served > sent0
    assert after["sent"] - before["sent"] == total and after["datagrams"] - before["datagrams"] == total
    assert len(got) == total  # loopback, one message to a datagram
    assert after["bytes_sent"] - before["bytes_sent"] == sum(map(len, got))


def test_a_refused_peer_is_a_counted_drop_not_an_error() -> None:
    p = Pty(listen=False)
    try:
        data = _frames(1.0, t0_s=25.0)
        writer = threading.Thread(target=lambda: [os.write(p.master, data[a : a + 24]) or time.sleep(0.002)
                                                  for a in range(0, len(data), 24)])
        writer.start()
        deadline = time.monotonic() + 10.0
        in0, c0 = p.pipeline.counters.samples_in, asdict(p.sink.counters)
        while p.pipeline.counters.samples_in - in0 < RATE_HZ and time.monotonic() < deadline:
            assert p.step.serve(time.monotonic_ns() + 100_000_000) >= 0
        writer.join()
        c = asdict(p.sink.counters)
        sent, dropped = c["sent"] - c0["sent"], c["dropped"] - c0["dropped"]
        assert p.pipeline.counters.samples_in - in0 == RATE_HZ  # the input goes on
        assert dropped > 0 and sent + dropped == RATE_HZ  # every message sent or counted dropped
        assert c["datagrams"] - c0["datagrams"] == sent  # one message to a datagram: only those sent count
    finally:
        p.close()


def test_an_unplugged_device_raises_device_lost(pty_path: Pty) -> None:
    os.close(pty_path.master)  # the far end gone: the pty's reads fail (EIO)
    with pytest.raises(DeviceLost) as e:
        pty_path.step.serve(time.monotonic_ns() + 1_000_000_000)
    assert e.value.errno is not None
    port = pty_path.drv.compiled_port()
    assert port is None or port.fd == -1  # the port was dropped, as a failed read drops it


def test_a_source_without_a_descriptor_falls_back_to_one_call_per_wake_up() -> None:
    """``serve`` on an in-process source (no ``fileno``) makes the calls ``run_once`` makes."""
    data = stream(120.0, 5)
    cuts = random_cuts(data, 5)
    ref, fallback = Setup(data, cuts), Setup(data, cuts)
    try:
        run_fused(ref)
        port = fallback.drv.compiled_port()
        assert port is None or port.fd == -1
        step = SerialRowsStep(fallback.drv, fallback.pipeline, fallback.sink)
        serve_until(fallback, step, lambda: fallback.src.done, 1_000_000_000)
    finally:
        ref.close()
        fallback.close()
    assert step.served == 0 and step.calls > 1000
    assert fallback.datagrams == ref.datagrams
