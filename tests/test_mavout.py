"""MAVLink output: MavlinkSink -> a pymavlink receiver over UDP on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from gyrod.errors import ConfigError
from gyrod.mavlink import dialect as mav
from gyrod.outputs.mavout import MavlinkSink, SinkState, encode_highres_imu
from gyrod.samples import SampleFlag

GYRO = int(mav.HighresImuUpdated.gyro())
TEMP = int(mav.HighresImuUpdated.TEMPERATURE)


@pytest.fixture
def receiver() -> Iterator[Any]:
    rx = mav.open_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    yield rx
    rx.close()


def _port(rx: Any) -> int:
    return int(rx.port.getsockname()[1])


def _recv(rx: Any, mtype: str, n: int, timeout_s: float = 3.0) -> list[Any]:
    got: list[Any] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        m = rx.recv_match(type=mtype, blocking=True, timeout=0.1)
        if m is not None:
            got.append(m)
    return got


def test_bit_values_match_the_common_dialect() -> None:
    assert GYRO == 0x38
    assert TEMP == 0x1000
    assert mav.MavType.IMU == 40


@pytest.mark.parametrize("per_datagram", [1, 7])
def test_highres_imu_fields_units_and_bits(receiver: Any, per_datagram: int) -> None:
    rng = np.random.default_rng(7)
    n = 20
    t_us = 1_000_000 + 2500 * np.arange(n, dtype=np.int64)
    rate = rng.normal(0.0, 0.5, (n, 3))
    rate[4, 2] = np.nan
    temp = 30.0 + rng.normal(0.0, 1.0, n)
    temp[6] = np.nan
    flags = np.full(n, int(SampleFlag.TEMP_VALID), np.uint32)
    flags[8] = 0  # temperature present but not marked valid: not sent as valid
    with MavlinkSink(f"udpout:127.0.0.1:{_port(receiver)}", system_id=3, component_id=200,
                     imu_id=2, frames_per_datagram=per_datagram) as sink:
        assert sink.send_samples(t_us, rate, temp, flags) == n
        got = _recv(receiver, "HIGHRES_IMU", n)
        assert sink.counters.sent == n and sink.counters.dropped == 0
        assert sink.counters.datagrams == math.ceil(n / per_datagram)
    assert len(got) == n
    assert receiver.mav.total_receive_errors == 0
    for i, m in enumerate(got):
        assert m.get_srcSystem() == 3 and m.get_srcComponent() == 200
        assert m.id == 2
        assert m.time_usec == t_us[i]
        for ax, name in enumerate(("xgyro", "ygyro", "zgyro")):
            if np.isfinite(rate[i, ax]):
                assert getattr(m, name) == pytest.approx(rate[i, ax], rel=1e-6, abs=1e-7)
        want = GYRO
        if i == 4:
            want &= ~int(mav.HighresImuUpdated.ZGYRO)
        if i not in (6, 8):
            want |= TEMP
            assert m.temperature == pytest.approx(temp[i], rel=1e-6)
        assert m.fields_updated == want, i
    seqs = [m.get_seq() for m in got]
    assert seqs == [(seqs[0] + k) % 256 for k in range(n)]


def test_frames_equal_a_plain_pymavlink_encoding() -> None:
    rng = np.random.default_rng(11)
    n = 300  # wraps the sequence number
    t_us = rng.integers(0, 2**40, n)
    rate = rng.normal(0.0, 1.0, (n, 3))
    rate[3, 1] = np.nan
    rate[5] = 0.0  # long zero tail: strong truncation
    temp = rng.normal(30.0, 5.0, n)
    valid = rng.random(n) > 0.5
    mine = mav.common.MAVLink(None, srcSystem=1, srcComponent=200)
    mine.seq = 250
    buf, ends = encode_highres_imu(mine, t_us, rate, temp, valid, imu_id=0)
    assert mine.seq == (250 + n) % 256
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=200)
    enc.seq = 250
    start = 0
    for i in range(n):
        fin = np.isfinite(rate[i])
        fu = sum(b for b, f in zip((8, 16, 32), fin, strict=True) if f) | (TEMP if valid[i] else 0)
        g = [float(x) if f else 0.0 for x, f in zip(rate[i], fin, strict=True)]
        ref = enc.highres_imu_encode(int(t_us[i]), 0, 0, 0, *g, 0, 0, 0, 0, 0, 0,
                                     float(temp[i]) if valid[i] else 0.0, fu, 0).pack(enc)
        enc.seq = (enc.seq + 1) % 256
        assert buf[start : ends[i]] == ref, i
        start = int(ends[i])
    assert start == len(buf)


def test_heartbeat_and_named_float(receiver: Any) -> None:
    now = [100.0]
    with MavlinkSink(f"udpout:127.0.0.1:{_port(receiver)}", clock=lambda: now[0]) as sink:
        for state in SinkState:
            assert sink.send_heartbeat(state)
        hbs = _recv(receiver, "HEARTBEAT", 3)
        assert [h.system_status for h in hbs] == [
            mav.MavState.BOOT, mav.MavState.ACTIVE, mav.MavState.CRITICAL]
        assert all(h.type == 40 and h.autopilot == mav.MavAutopilot.INVALID for h in hbs)
        assert sink.send_named_float("bias_x", 0.125, 1234)
        assert not sink.send_named_float("bias_x", 0.25, 1240)  # within 0.1 s: limited
        assert sink.send_named_float("q_scale_zz", 2.5, 1240)  # 10 chars, another name
        now[0] += 0.1
        assert sink.send_named_float("bias_x", 0.5, 1334)
        assert sink.counters.rate_limited == 1
        nv = _recv(receiver, "NAMED_VALUE_FLOAT", 3)
        with pytest.raises(ConfigError):
            sink.send_named_float("elevenchars", 1.0, 0)
    assert [(m.name, m.value, m.time_boot_ms) for m in nv] == [
        ("bias_x", 0.125, 1234), ("q_scale_zz", 2.5, 1240), ("bias_x", 0.5, 1334)]


def test_closed_port_does_not_raise_and_counts_drops() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now: ICMP port unreachable -> ECONNREFUSED
    with MavlinkSink(f"udpout:127.0.0.1:{port}") as sink:
        total = 0
        for k in range(20):
            total += sink.send_samples([k], [[0.0, 0.0, 0.0]])
            time.sleep(0.002)
        c = sink.counters
        assert c.sent + c.dropped == 20
        assert c.dropped >= 1
        assert total == c.sent


def test_bad_urls() -> None:
    for url in ("tcp:127.0.0.1:5760", "udpout:127.0.0.1", "udpout:127.0.0.1:0", "nonsense"):
        with pytest.raises(ConfigError):
            MavlinkSink(url)


@pytest.mark.parametrize("length", [10, 50, 51, 100, 120, 150])
def test_statustext_chunks_end_with_a_null_as_mavlink_specifies(receiver: Any, length: int) -> None:
    """MAVLink STATUSTEXT: a text longer than 50 characters goes out as chunks sharing one
    non-zero id; a receiver takes a chunk holding a null as the last one, so a text of
    exactly 50 x k characters (k >= 2) needs an empty chunk after the k full ones."""
    text = "".join(chr(ord("a") + i % 26) for i in range(length))
    with MavlinkSink(f"udpout:127.0.0.1:{_port(receiver)}") as sink:
        assert sink.send_statustext(5, text)
    full, rest = divmod(length, 50)
    n = 1 if length <= 50 else full + 1
    got = _recv(receiver, "STATUSTEXT", n)
    assert len(got) == n and not _recv(receiver, "STATUSTEXT", 1, timeout_s=0.3)
    assert [m.chunk_seq for m in got] == list(range(n))
    assert len({m.id for m in got}) == 1 and (got[0].id == 0) == (n == 1)
    texts = [m.text for m in got]  # up to the first null of the 50-character field
    if n > 1:  # every chunk but the last is full (no null); the last holds one
        assert all(len(t) == 50 for t in texts[:-1]) and len(texts[-1]) < 50
    assert "".join(texts) == text


def _datagrams(sock: socket.socket, timeout_s: float = 0.5) -> list[bytes]:
    """Every datagram waiting on ``sock``, until none arrives for ``timeout_s``."""
    got: list[bytes] = []
    sock.settimeout(timeout_s)
    while True:
        try:
            got.append(sock.recv(65536))
        except TimeoutError:
            return got


@pytest.mark.parametrize("signed", [False, True])
def test_sink_bytes_equal_pymavlink_with_heartbeats_between(signed: bool) -> None:
    """The sink's compiled HIGHRES_IMU encoder and pymavlink's encoder for the rare messages
    share one sequence number and signing timestamp: every datagram equals what one
    pymavlink encoder alone would have packed, in order."""
    from gyrod.hotpath.mavlink_kernel import EncState

    key = bytes(range(32)) if signed else None
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rng = np.random.default_rng(5)
    try:
        sink = MavlinkSink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", 7, 200, 2, frames_per_datagram=3,
                           signing_key=key, link_id=4, named_float_max_hz=0.0)
        ref = mav.common.MAVLink(None, srcSystem=7, srcComponent=200)
        if key is not None:
            ref.signing.secret_key, ref.signing.sign_outgoing, ref.signing.link_id = key, True, 4
            ref.signing.timestamp = int(sink._hi.state[EncState.SIGN_TS])
        want: list[bytes] = []
        got: list[bytes] = []

        def samples(n: int) -> None:
            t = 10_000 + 1000 * np.arange(n, dtype=np.int64) + len(want) * 10**6
            r = rng.normal(0.0, 0.3, (n, 3))
            temp = rng.normal(30.0, 1.0, n)
            fl = np.full(n, int(SampleFlag.TEMP_VALID), np.uint32)
            assert sink.send_samples(t, r, temp, fl) == n
            frames = []
            for i in range(n):
                frames.append(ref.highres_imu_encode(int(t[i]), 0, 0, 0, *map(float, r[i]), 0, 0, 0, 0, 0, 0,
                                                     float(temp[i]), GYRO | TEMP, 2).pack(ref))
                ref.seq = (ref.seq + 1) % 256
            want.extend(b"".join(frames[a : a + 3]) for a in range(0, n, 3))

        for _ in range(120):  # past a sequence wrap
            samples(int(rng.integers(1, 8)))
            sink.send_heartbeat(SinkState.ACTIVE)
            want.append(ref.heartbeat_encode(40, 8, 0, 0, int(SinkState.ACTIVE.value)).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            sink.send_named_float("bias_x", 0.25, 1234)
            want.append(ref.named_value_float_encode(1234, b"bias_x", 0.25).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            got.extend(_datagrams(rx, 0.02))  # as they come: the receive buffer is not the test
        got.extend(_datagrams(rx))
        assert sink.counters.dropped == 0
        sink.close()
    finally:
        rx.close()
    assert len(got) == len(want)
    assert got == want


@pytest.mark.parametrize("rows", [False, True])
def test_unencodable_samples_are_dropped_and_counted_not_raised(receiver: Any, rows: bool) -> None:
    sink = MavlinkSink(f"udpout:127.0.0.1:{_port(receiver)}")
    t = np.arange(6, dtype=np.int64) * 1000 + 5000
    t[1] = -3  # MAVLink's time_usec is unsigned
    r = np.zeros((6, 3))
    r[4, 0] = 1e39  # beyond float32
    if rows:  # the daemon's rows path
        assert sink.compiled_output().send_rows(t, r, np.full(6, np.nan), np.zeros(6, np.uint32), False) == 4
    else:
        assert sink.send_samples(t, r) == 4
    assert sink.counters.unencodable == 2 and sink.counters.sent == 4
    got = _recv(receiver, "HIGHRES_IMU", 4)
    assert [m.time_usec for m in got] == [5000, 7000, 8000, 10000]
    sink.close()
