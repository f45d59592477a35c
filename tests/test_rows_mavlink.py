"""MAVLink in through the compiled path (gyrod.compiled_path.rows_host.RawImuRowsStep: recvfrom,
RAW_IMU parse, ms-rate's steady state, HIGHRES_IMU encode and send in one compiled loop)
against the daemon's block path on the same stream, end to end in the daemon.

A flight controller's RAW_IMU stream (mrad/s, 200 Hz) with a warm-up, turns, other
telemetry messages, two frames in one datagram, a corrupt frame, a repeated sample (out of
order) and lost samples (a gap) goes over real UDP on 127.0.0.1 to ``gyrod --mavlink udpin:``
with one ``udpout:`` output, once with the compiled path and once with it turned off
(``Daemon._compiled_path`` returning None: the block path).  Every HIGHRES_IMU (time and the
gyro fields as float32 bit patterns) and every counter must be equal, most wake-ups must run
in the compiled loop, and the sender must get the daemon's HEARTBEAT (the new peer greeted
from the compiled loop's report)."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gyrod.compiled_path import rows_host

RATE_HZ = 200
N = 30 * RATE_HZ
KEY = bytes(range(32))

pytestmark = [
    pytest.mark.skipif(not rows_host.available(), reason="the fused call's library is not built beside built callees"),
    pytest.mark.skipif(not rows_host.SERVES, reason="the compiled loop's C calls are Linux's"),
]


def flight_controller(signing_key: bytes | None) -> list[bytes]:
    """The datagrams of the stream (module docstring), MAVLink 2, signed with ``signing_key``."""
    from gyrod.mavlink import dialect as mav
    from gyrod.mavlink.signing import setup_outgoing

    rng = np.random.default_rng(11)
    enc = mav.mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.WIRE_PROTOCOL_VERSION = "2.0"
    if signing_key is not None:
        setup_outgoing(enc, signing_key, 0)
    t = np.arange(N)
    rate = rng.normal(0.0, 4.0, (N, 3)) + np.array([3.0, -2.0, 1.0])  # mrad/s: noise and a bias
    turn = (t > 14 * RATE_HZ) & (t < 16 * RATE_HZ)
    rate[turn, 2] += 500.0 * np.sin(np.pi * (t[turn] - 14 * RATE_HZ) / (2 * RATE_HZ))
    gyro = np.round(rate).astype(int)
    out: list[bytes] = []
    k = 0
    while k < N:
        if k == 24 * RATE_HZ:
            k += 3  # lost samples: a gap
        t_us = 1_000_000 + k * 1_000_000 // RATE_HZ
        frame = bytes(enc.raw_imu_encode(t_us, 0, 0, 1000, *map(int, gyro[k]), 0, 0, 0, 0, 3000).pack(enc))
        if k == 20 * RATE_HZ:
            out.append(frame)  # repeated below: out of order
        if k == 22 * RATE_HZ:
            bad = bytearray(frame)
            bad[14] ^= 0xFF  # a corrupt frame (CRC)
            out.append(bytes(bad))
        elif k % 97 == 0 and k + 1 < N:
            k += 1
            t2 = 1_000_000 + k * 1_000_000 // RATE_HZ
            frame += bytes(enc.raw_imu_encode(t2, 0, 0, 1000, *map(int, gyro[k]), 0, 0, 0, 0, 3000).pack(enc))
            out.append(frame)  # two frames in one datagram
        else:
            out.append(frame)
        if k % 10 == 0:
            out.append(bytes(enc.attitude_encode(k * 5, 0.01, -0.02, 1.5, 0.0, 0.0, 0.0).pack(enc)))
        k += 1
    return out


def run_daemon(datagrams: list[bytes], compiled: bool, signing_key: bytes | None,
               monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> tuple[list[tuple[int, ...]], Any, int]:
    """A daemon in this process, ``--mavlink udpin:`` on 127.0.0.1 and one ``udpout:`` output
    (real UDP sockets), fed ``datagrams`` a little faster than real time; the HIGHRES_IMU it
    sent (time_usec, gyro bit patterns), the daemon, and the HEARTBEATs the sender got."""
    from pymavlink.dialects.v20 import common as mav

    from gyrod.config import build_config
    from gyrod.daemon import Daemon

    if not compiled:
        monkeypatch.setattr(Daemon, "_compiled_path", lambda self: None)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tx.setblocking(False)
    settings: dict[str, Any] = {"mavlink": "udpin:127.0.0.1:0", "warmup_s": 8.0, "status": "off", "refit_s": 1e6,
                                "out": (f"udpout:127.0.0.1:{rx.getsockname()[1]}",)}
    if signing_key is not None:
        key_file = tmp_path / "key"
        key_file.write_bytes(signing_key)
        key_file.chmod(0o600)
        settings["signing_key"] = str(key_file)
    d = Daemon(build_config({}, settings))
    d.open_endpoints()
    port = d.source.driver.local_address()[1]  # type: ignore[attr-defined]
    got: list[tuple[int, ...]] = []
    parser = mav.MAVLink(None)
    heartbeats = [0]
    back = mav.MAVLink(None)

    def drain() -> None:
        while True:
            try:
                dgram = rx.recv(65536)
            except BlockingIOError:
                break
            for m in parser.parse_buffer(dgram) or []:
                if m.get_type() == "HIGHRES_IMU":
                    gyro = np.array([m.xgyro, m.ygyro, m.zgyro], np.float32).view(np.uint32)
                    got.append((int(m.time_usec), *map(int, gyro)))
        while True:
            try:
                dgram = tx.recv(65536)
            except BlockingIOError:
                break
            heartbeats[0] += sum(m.get_type() == "HEARTBEAT" for m in back.parse_buffer(dgram) or [])

    def feed() -> None:
        for a in range(0, len(datagrams), 5):  # 5 datagrams every 5 ms: ~1,000 a second
            for dg in datagrams[a : a + 5]:
                tx.sendto(dg, ("127.0.0.1", port))
            time.sleep(0.005)
            drain()
        deadline = time.monotonic() + 30.0  # then until the daemon has taken every sample
        seen = -1
        while time.monotonic() < deadline and d.pipeline.counters.samples_in != seen:
            seen = d.pipeline.counters.samples_in
            time.sleep(0.5)
            drain()
        d.stop_requested = True

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        d.run()
    finally:
        writer.join()
        d.close()
    drain()
    rx.close()
    tx.close()
    return got, d, heartbeats[0]


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_mavlink_in_compiled_path_sends_what_the_block_path_sends(signed: bool, monkeypatch: pytest.MonkeyPatch,
                                                                  tmp_path: Path) -> None:
    key = KEY if signed else None
    datagrams = flight_controller(key)
    hot, d_hot, hb_hot = run_daemon(datagrams, True, key, monkeypatch, tmp_path)
    ref, d_ref, _ = run_daemon(datagrams, False, key, monkeypatch, tmp_path)
    step = d_hot._rows_step
    assert step is not None and d_ref._rows_step is None
    assert step.calls > 0.5 * N and step.served > 0.9 * step.calls  # most wake-ups in the compiled loop
    assert step.handed_back > 0  # the warm-up, the repeated sample and the gap took the block path
    assert hb_hot >= 1  # the flight controller was greeted from the compiled path
    assert len(hot) > 0.9 * N
    assert hot == ref
    c_hot, c_ref = d_hot.pipeline.counters.as_dict(), d_ref.pipeline.counters.as_dict()
    assert c_hot == c_ref and c_hot["gaps"] >= 1
    i_hot, i_ref = d_hot.source.counters_dict(), d_ref.source.counters_dict()
    for c in (i_hot, i_ref):
        c.pop("heartbeats_sent")  # wall-clock timers
    assert i_hot == i_ref and i_hot["other_messages"] > 500
    if signed:  # the repeated frame is a replay
        assert i_hot["replayed"] >= 1 and i_hot["imu_samples"] > 0.9 * N
    else:
        assert c_hot["out_of_order"] >= 1 and i_hot["bad_data"] >= 1
