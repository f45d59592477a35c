"""``--record`` keeps every sample: the sampler board on a real pty (frames written by the
test with known sequence numbers, at ``RATE_HZ`` in wall time, only after the daemon has
opened the port), the daemon a subprocess.

* SIGTERM while samples flow: the recording holds exactly the samples the daemon received
  (``samples_in``), sequence 0.. contiguous, and the file is complete (flushed and closed).
* kill -9 while samples flow: the recording holds every sample up to at most about the last
  second before the kill (the recorder flushes at least once a second, also from the
  daemon's timers), contiguous from the first."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from e2e_util import finish, free_udp_port, gyrod

from gyrod.drivers.adxrs300 import AdcModel, WireFormat, encode_binary_many
from gyrod.lab.emulate import PtyBoard
from gyrod.mavlink import dialect as mav

RATE_HZ = 1000
PERIOD_US = 1_000_000 // RATE_HZ
ADC = AdcModel()


class Board(threading.Thread):
    """Frames seq k, t_us k * period, ``rate_hz`` in wall time (written every 5 ms) on the
    pty; a full pty is waited on, never dropped.  ``timeline`` is (wall time, samples written)."""

    def __init__(self, board: PtyBoard, seed: int, rate_hz: int = RATE_HZ) -> None:
        super().__init__(daemon=True)
        self.board = board
        self.rate_hz = rate_hz
        self.period_us = 1_000_000 // rate_hz
        self.rng = np.random.default_rng(seed)
        self.k = 0
        self.timeline: list[tuple[float, int]] = []
        self.error: str | None = None
        self._stop_event = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self._stop_event.is_set():
            due = min(int((time.monotonic() - t0) * self.rate_hz), 60_000)  # seq stays below 2**16
            if due > self.k:
                n = due - self.k
                seq = np.arange(self.k, due)
                counts = ADC.rate_to_counts(0.002 + 0.001 * self.rng.standard_normal((n, 3)))
                data = memoryview(encode_binary_many(seq, seq * self.period_us, counts, np.full(n, 1500)))
                while data and not self._stop_event.is_set():
                    try:
                        data = data[os.write(self.board.master, data):]
                    except BlockingIOError:
                        time.sleep(0.001)
                    except OSError as e:  # the reader is gone (killed daemon): stop writing
                        self.error = str(e)
                        return
                self.k = due
                self.timeline.append((time.monotonic(), self.k))
            self.board.drain_echo()
            time.sleep(0.005)

    def written_by(self, t: float) -> int:
        """Samples completely written at wall time t."""
        return max([k for tt, k in self.timeline if tt <= t], default=0)

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)


def wait_heartbeat(port: int, timeout_s: float) -> Any:
    """A pymavlink receiver on 127.0.0.1:port once the daemon's first HEARTBEAT arrived (the
    daemon sends heartbeats only after its input is open)."""
    conn: Any = mav.mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    assert m is not None, "daemon sent no heartbeat"
    return conn


def recorded(path: Path) -> tuple[np.ndarray, bool]:
    """The rows of a recording made of complete lines (a kill may leave a torn last line),
    and whether the file ended on a line end."""
    raw = path.read_bytes()
    complete = raw.endswith(b"\n")
    text = raw[: raw.rfind(b"\n") + 1].decode("ascii")
    assert text, f"nothing on disk in {path} ({len(raw)} bytes)"
    header, *lines = text.splitlines()
    assert header == "t_us,seq,gx_rad_s,gy_rad_s,gz_rad_s,temp_c,flags"
    rows = np.array([[int(v) for v in ln.split(",")[:2]] for ln in lines], np.int64).reshape(-1, 2)
    return rows, complete


def start(tmp_path: Path) -> tuple[PtyBoard, Any, Path, Any]:
    link, rec = tmp_path / "gyro0", tmp_path / "rec.csv"
    board = PtyBoard(WireFormat.BINARY, ADC, link=str(link))
    p_out = free_udp_port()
    daemon = gyrod("--port", str(link), "--record", str(rec), "--out", f"udpout:127.0.0.1:{p_out}",
                   "--warmup-s", "1", "--method", "ms-fakf", "--summary-json", "--status", "off")
    return board, daemon, rec, p_out


def test_sigterm_recording_holds_every_sample_received(tmp_path: Path) -> None:
    board, daemon, rec, p_out = start(tmp_path)
    writer = Board(board, seed=51)
    try:
        gs = wait_heartbeat(p_out, 60)
        writer.start()
        time.sleep(3.3)  # several flushes, and a part-second of rows after the last one
        daemon.send_signal(signal.SIGTERM)
        t_term = time.monotonic()
        out, err = finish(daemon)
        writer.stop()
        gs.close()
    finally:
        if daemon.poll() is None:
            finish(daemon)
        writer.stop()
        board.close()
    assert daemon.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    n_in = summary["pipeline"]["samples_in"]
    rows, complete = recorded(rec)
    assert complete, "the recording does not end on a complete line: not flushed and closed"
    seq = rows[:, 1]
    # exactly what the daemon received, nothing more, nothing less, in order from the first sent
    assert seq.size == n_in, (seq.size, n_in, err)
    assert np.array_equal(seq, np.arange(n_in)), "sequence not contiguous from 0"
    assert np.array_equal(rows[:, 0], seq * PERIOD_US)
    # and the daemon received all that was written up to shortly before the signal
    assert n_in <= writer.k
    assert n_in >= writer.written_by(t_term - 0.3), (n_in, writer.written_by(t_term - 0.3))
    assert summary["input"]["crc_errors"] == 0 and summary["pipeline"]["gaps"] == 0


@pytest.mark.parametrize("rate_hz", [RATE_HZ, 10])
def test_kill_9_recording_loses_at_most_the_last_second(tmp_path: Path, rate_hz: int) -> None:
    """At 1 kHz under load; at 10 Hz the file's 8 KiB user-space buffer would hold ~8 s of
    rows, so only the once-a-second flush (from the daemon's timers) gets them to disk."""
    board, daemon, rec, p_out = start(tmp_path)
    writer = Board(board, seed=52, rate_hz=rate_hz)
    try:
        gs = wait_heartbeat(p_out, 60)
        writer.start()
        time.sleep(3.5)
        t_kill = time.monotonic()
        daemon.send_signal(signal.SIGKILL)
        daemon.wait(timeout=10)
        writer.stop()
        gs.close()
    finally:
        if daemon.poll() is None:
            finish(daemon)
        writer.stop()
        board.close()
    assert daemon.returncode == -signal.SIGKILL
    rows, _ = recorded(rec)
    seq = rows[:, 1]
    assert seq.size > 0 and seq[0] == 0
    assert np.array_equal(seq, np.arange(seq.size)), "a sample missing inside the recording"
    # flushed at least once a second: everything written up to 1.2 s before the kill is on disk
    assert seq[-1] + 1 >= writer.written_by(t_kill - 1.2), (int(seq[-1]), writer.written_by(t_kill - 1.2))
    assert seq[-1] < writer.k
