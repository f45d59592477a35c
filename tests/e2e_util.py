"""Helpers for end-to-end tests: free loopback ports, a MAVLink receiver thread, and
gyrod subprocesses that are always reaped."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Received:
    highres: list[tuple[int, float, float, float, int]] = field(default_factory=list)
    heartbeats: list[int] = field(default_factory=list)
    named: dict[str, float] = field(default_factory=dict)
    named_all: dict[str, list[float]] = field(default_factory=dict)
    statustext: list[tuple[int, str]] = field(default_factory=list)


class Receiver(threading.Thread):
    """A ground station on 127.0.0.1:port collecting HIGHRES_IMU, HEARTBEAT system_status
    and NAMED_VALUE_FLOAT until stopped."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.got = Received()
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            kind = m.get_type()
            if kind == "HIGHRES_IMU":
                self.got.highres.append((m.time_usec, m.xgyro, m.ygyro, m.zgyro, m.fields_updated))
            elif kind == "HEARTBEAT":
                self.got.heartbeats.append(m.system_status)
            elif kind == "NAMED_VALUE_FLOAT":
                self.got.named[m.name] = m.value
                self.got.named_all.setdefault(m.name, []).append(m.value)
            elif kind == "STATUSTEXT":
                self.got.statustext.append((m.severity, m.text))

    def wait_for(self, predicate: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate(self.got):
                return True
            time.sleep(0.05)
        return False

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)
        self.conn.close()


def gyrod(*args: str, **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "gyrod", *args], text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, **kw)


def finish(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> tuple[str, str]:
    """SIGTERM the process (if running) and return its stdout, stderr."""
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


class GroundStation(threading.Thread):
    """A ground station on 127.0.0.1:port timing what arrives: ``imu`` holds (arrival
    monotonic time, time_usec) of every HIGHRES_IMU, ``heartbeats`` (arrival, system_status)."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.imu: list[tuple[float, int]] = []
        self.heartbeats: list[tuple[float, int]] = []
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "HIGHRES_IMU":
                self.imu.append((time.monotonic(), int(m.time_usec)))
            elif m.get_type() == "HEARTBEAT":
                self.heartbeats.append((time.monotonic(), int(m.system_status)))

    def wait(self, predicate: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(0.01)
        return False

    def first_imu_at_or_after(self, t_us: int, timeout_s: float) -> float | None:
        """Arrival time of the first HIGHRES_IMU with time_usec >= t_us (None on timeout).
        Scans only what arrived since the last look, so waiting stays cheap."""
        seen = 0
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            now_len = len(self.imu)
            for arrived, t in self.imu[seen:now_len]:
                if t >= t_us:
                    return arrived
            seen = now_len
            time.sleep(0.005)
        return None

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)
        self.conn.close()
