"""MAVLink input lost, and outputs nobody takes, through the real daemon (a subprocess) on
127.0.0.1: a UDP flight controller that falls silent and resumes, a TCP link the server
resets (and a server that is gone for a while), and outputs to a closed port and to a
socket nobody reads.

The flight controller is in the test: RAW_IMU (gyro in mrad/s, ArduPilot's units) at
``RATE_HZ`` in wall time, sample k at sensor time ``k * PERIOD_US``, so that samples due
while it is silent are never sent (a gap of known length).  The ground station is a
pymavlink receiver (HIGHRES_IMU and HEARTBEAT, with arrival times)."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from typing import Any

import numpy as np
from e2e_util import GroundStation, finish, free_udp_port, gyrod

from gyrod.drivers.mavlink_in import MavlinkDriver
from gyrod.mavlink import dialect as mav

RATE_HZ = 200
PERIOD_US = 1_000_000 // RATE_HZ
MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 4, 5


def summary_of(stdout: str) -> dict[str, Any]:
    return dict(json.loads(stdout.strip().splitlines()[-1]))


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])




class FlightController(threading.Thread):
    """RAW_IMU at RATE_HZ in wall time through ``write(bytes)``; :attr:`silent` holds the
    sending (the samples due meanwhile are skipped: a gap).  ``sent`` counts samples written."""

    def __init__(self, write: Any, seed: int) -> None:
        super().__init__(daemon=True)
        self.write = write
        self.enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rng = np.random.default_rng(seed)
        self.silent = threading.Event()
        self.lock = threading.Lock()
        self.k = 0
        self.sent = 0
        self.last_sent_t_us = -1
        self.t0 = time.monotonic()
        self._stop_event = threading.Event()

    def frames(self, k0: int, k1: int) -> bytes:
        g = np.rint(2.0 + 1.0 * self.rng.standard_normal((k1 - k0, 3))).astype(int).tolist()
        out = []
        for k, (x, y, z) in zip(range(k0, k1), g, strict=True):
            out.append(self.enc.raw_imu_encode(k * PERIOD_US, 0, 0, 1000, x, y, z, 0, 0, 0, 0, 2500).pack(self.enc))
            self.enc.seq = (self.enc.seq + 1) % 256
        return b"".join(out)

    def run(self) -> None:
        while not self._stop_event.is_set():
            with self.lock:
                due = int((time.monotonic() - self.t0) * RATE_HZ)
                if due > self.k:
                    if not self.silent.is_set():
                        try:
                            self.write(self.frames(self.k, due))
                            self.sent += due - self.k
                            self.last_sent_t_us = (due - 1) * PERIOD_US
                        except OSError:  # link down: these samples are lost, like on a real link
                            pass
                    self.k = due
            time.sleep(0.005)

    def next_t_us(self) -> int:
        with self.lock:
            return self.k * PERIOD_US

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)


def states_between(gs: GroundStation, t0: float, t1: float) -> list[int]:
    return [st for t, st in list(gs.heartbeats) if t0 <= t <= t1]


# ------------------------------------------------------------------------------ UDP silence


def test_udp_flight_controller_silent_3_s_then_resumes() -> None:
    p_in, p_out = free_udp_port(), free_udp_port()
    gs = GroundStation(p_out)
    gs.start()
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}",
                   "--warmup-s", "1", "--method", "ms-fakf", "--summary-json", "--status", "off")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", p_in))
    fc = FlightController(tx.send, seed=31)
    try:
        assert gs.wait(lambda: bool(gs.heartbeats), 60), "daemon sent no heartbeat"
        fc.start()
        assert gs.wait(lambda: MAV_STATE_ACTIVE in [s for _, s in gs.heartbeats], 20), "never ACTIVE"
        assert gs.first_imu_at_or_after(0, 10) is not None
        time.sleep(1.0)
        fc.silent.set()
        t_silent = time.monotonic()
        last_before = fc.last_sent_t_us
        time.sleep(3.0)
        fc.silent.clear()
        t_resume = time.monotonic()
        t_next = fc.next_t_us()
        arrived = gs.first_imu_at_or_after(t_next, 5.0)
        assert arrived is not None, "no output after the flight controller resumed"
        time.sleep(2.5)  # long enough for a heartbeat after the resume, and more samples
        alive = daemon.poll() is None
        fc.silent.set()
        time.sleep(0.3)
    finally:
        fc.stop()
        out, err = finish(daemon)
        tx.close()
        gs.stop()
    assert alive, err
    assert daemon.returncode == 0, err
    # heartbeat: CRITICAL during the silence (after STALL_S = 1 s), ACTIVE before and again after
    assert MAV_STATE_ACTIVE in states_between(gs, 0.0, t_silent), gs.heartbeats
    silence = states_between(gs, t_silent + 1.2, t_resume)
    assert silence and all(s == MAV_STATE_CRITICAL for s in silence), (silence, gs.heartbeats)
    after = states_between(gs, arrived + 0.1, t_resume + 2.5)
    assert after and after[-1] == MAV_STATE_ACTIVE, gs.heartbeats
    assert arrived - t_resume < 1.5  # output follows the stream (generous: a loaded 2-core machine)
    s = summary_of(out)
    p = s["pipeline"]
    assert p["samples_in"] == fc.sent, err  # nothing lost on loopback, before or after
    # one gap: the samples due while silent, counted (sensor time went on)
    assert p["gaps"] == 1, p
    assert p["samples_missing"] == (t_next - last_before) // PERIOD_US - 1, (p, t_next, last_before)
    assert p["rewarmups"] == 0  # 3 s is under long_gap_s (5 s): the filter state is kept
    # samples after the resume were output
    assert any(t >= t_next for _, t in gs.imu)
    assert s["internal_errors"] == 0


# ------------------------------------------------------------------------------ TCP reset


class TcpServer(threading.Thread):
    """A flight controller as a TCP server on 127.0.0.1:port.  :meth:`reset` aborts the
    current connection with a RST (SO_LINGER 0); :meth:`go_away` also closes the listening
    socket for ``seconds``, so that connects are refused meanwhile."""

    def __init__(self, port: int, seed: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.lock = threading.Lock()
        self.conn: socket.socket | None = None
        self.accepted = 0
        self.listener: socket.socket | None = self._listen()
        self.fc = FlightController(self._write, seed)
        self._stop_event = threading.Event()

    def _listen(self) -> socket.socket:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(1)
        s.settimeout(0.05)
        return s

    def _write(self, data: bytes) -> None:
        c = self.conn
        if c is None:
            raise OSError("no connection")
        c.sendall(data)

    def run(self) -> None:
        self.fc.start()
        while not self._stop_event.is_set():
            with self.lock:
                listener = self.listener
            if listener is None or self.conn is not None:
                time.sleep(0.01)
                continue
            try:
                c, _ = listener.accept()
            except (TimeoutError, OSError):
                continue
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self.lock:
                self.conn = c
                self.accepted += 1

    def _abort(self) -> None:
        c, self.conn = self.conn, None
        if c is not None:
            c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            c.close()

    def reset(self) -> None:
        with self.fc.lock, self.lock:
            self._abort()

    def go_away(self) -> None:
        with self.fc.lock, self.lock:
            # the listener first: a daemon reconnecting at once after the abort must be refused,
            # not left in the old listener's backlog (its close would reset that connection too:
            # seen on a loaded machine as a third reset)
            assert self.listener is not None
            self.listener.close()
            self.listener = None
            self._abort()

    def come_back(self) -> float:
        with self.lock:
            self.listener = self._listen()
        return time.monotonic()

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)
        self.fc.stop()
        with self.lock:
            self._abort()
            if self.listener is not None:
                self.listener.close()


def test_tcp_input_reset_by_the_server_reconnects_with_capped_backoff() -> None:
    p_in, p_out = free_tcp_port(), free_udp_port()
    gs = GroundStation(p_out)
    gs.start()
    server = TcpServer(p_in, seed=32)
    server.start()
    daemon = gyrod("--mavlink", f"tcp:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}",
                   "--warmup-s", "1", "--method", "ms-fakf", "--summary-json", "--status", "off")
    try:
        assert gs.wait(lambda: MAV_STATE_ACTIVE in [s for _, s in gs.heartbeats], 60), "never ACTIVE"
        time.sleep(0.5)
        # 1. the server resets the connection and accepts the next one at once
        server.reset()
        t_reset = time.monotonic()
        quick = gs.first_imu_at_or_after(server.fc.next_t_us() + PERIOD_US, 5.0)
        assert quick is not None, "no output after a reset"
        time.sleep(1.0)
        # 2. the server is gone for 2.5 s (connects refused): backoff up to 1 s, then back
        server.go_away()
        time.sleep(2.5)
        t_back = server.come_back()
        t_next = server.fc.next_t_us()
        resumed = gs.first_imu_at_or_after(t_next, 5.0)
        assert resumed is not None, "no output after the server came back"
        time.sleep(0.5)
        alive = daemon.poll() is None
    finally:
        out, err = finish(daemon)
        server.stop()
        gs.stop()
    assert alive, err
    assert daemon.returncode == 0, err
    assert quick - t_reset < 1.0
    # the server was listening again at t_back: one backoff step of at most 1 s, plus the loop
    assert resumed - t_back < 1.0 + 0.3, resumed - t_back
    s = summary_of(out)
    assert s["reconnects"] == 2, err
    assert server.accepted == 3
    assert s["input"]["link_lost"] == 2
    assert s["internal_errors"] == 0
    assert err.count("input lost") == 2 and err.count("input back") == 2, err
    assert "Traceback" not in err


def test_tcp_connect_attempt_does_not_block_the_heartbeat() -> None:
    """While the TCP server is gone the daemon keeps its 1 Hz heartbeat (CRITICAL): one
    connect attempt must not sleep.  pymavlink's ``mavtcp`` retries ``retries`` (3) times
    with ``reconnect_delay`` (1 s) sleeps and prints "... sleeping" on stdout, so each
    reconnect attempt of the daemon blocks its loop for 3 s."""
    port = free_tcp_port()
    t0 = time.monotonic()
    try:
        MavlinkDriver(f"tcp:127.0.0.1:{port}").open()
    except (OSError, mav.DeviceError):
        pass
    took = time.monotonic() - t0
    assert took < 0.5, f"one connect attempt to a closed port blocked {took:.1f} s"


# ------------------------------------------------------------------------------ outputs


def udp_drops(sock: socket.socket) -> int:
    """The kernel's drop count of a bound UDP socket (``/proc/net/udp``, last column)."""
    port = sock.getsockname()[1]
    with open("/proc/net/udp", encoding="ascii") as f:
        for line in f.readlines()[1:]:
            cols = line.split()
            if int(cols[1].split(":")[1], 16) == port:
                return int(cols[-1])
    raise AssertionError(f"port {port} not in /proc/net/udp")


def test_unreachable_and_unread_outputs_drop_and_count_without_holding_input_up() -> None:
    p_in, p_closed, p_gs = free_udp_port(), free_udp_port(), free_udp_port()
    gs = GroundStation(p_gs)
    gs.start()
    slow = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # bound, tiny buffer, never read
    slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    slow.bind(("127.0.0.1", 0))
    p_slow = slow.getsockname()[1]
    outs = {"closed": f"udpout:127.0.0.1:{p_closed}", "slow": f"udpout:127.0.0.1:{p_slow}",
            "gs": f"udpout:127.0.0.1:{p_gs}"}
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", outs["closed"], "--out", outs["slow"],
                   "--out", outs["gs"], "--warmup-s", "1", "--method", "ms-fakf", "--summary-json",
                   "--status", "off")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", p_in))
    fc = FlightController(tx.send, seed=33)
    try:
        assert gs.wait(lambda: bool(gs.heartbeats), 60), "daemon sent no heartbeat"
        fc.start()
        time.sleep(5.0)
        fc.silent.set()
        t_last = fc.last_sent_t_us
        assert gs.first_imu_at_or_after(t_last, 5.0) is not None, "the reachable output fell behind"
        alive = daemon.poll() is None
    finally:
        fc.stop()
        out, err = finish(daemon)
        tx.close()
        gs.stop()
    slow_drops = udp_drops(slow)
    slow.close()
    assert alive, err
    assert daemon.returncode == 0, err
    s = summary_of(out)
    p, o = s["pipeline"], s["outputs"]
    # input rate unaffected: every sample the flight controller sent came in and went out
    assert p["samples_in"] == fc.sent >= 5 * RATE_HZ - 50, (p, fc.sent)
    assert p["samples_out"] == p["samples_in"] and p["unmodelled_out"] == p["warmup_samples"]  # the warm-up's too
    assert sum(1 for _, t in gs.imu) == p["samples_out"]
    # every output was offered the same messages; each is sent, dropped or rate-limited (counted)
    offered = {k: o[u]["sent"] + o[u]["dropped"] + o[u]["rate_limited"] for k, u in outs.items()}
    assert offered["closed"] == offered["slow"] == offered["gs"], o
    assert offered["gs"] >= p["samples_out"]
    # closed port: ICMP port unreachable turns the next send into ECONNREFUSED: dropped, counted
    assert o[outs["closed"]]["dropped"] > offered["closed"] // 4, o
    assert o[outs["gs"]]["dropped"] == 0
    # unread socket: the kernel takes every datagram (a local UDP send does not block or
    # fail on the *receiver's* full buffer) and drops it at the receiver, where the sender
    # cannot see it; gyrod counts them as sent, the receiver's kernel as dropped
    assert slow_drops > 0
    assert o[outs["slow"]]["dropped"] + slow_drops > 0
    assert s["internal_errors"] == 0
