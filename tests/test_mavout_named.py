"""NAMED_VALUE_FLOAT diagnostics: MavlinkSink.send_named_floats (one compiled call, one
datagram) against pymavlink's own encoding, and the per-name contract of send_named_float
(names, rate limit, NaN, what MAVLink cannot carry, failed sends)."""

from __future__ import annotations

import math
import socket
import struct
import time
from typing import Any

import numpy as np
import pytest

from gyrod.errors import ConfigError
from gyrod.hotpath.mavlink_host import HighresImuEncoder, named_float_names
from gyrod.hotpath.mavlink_kernel import MAX_NAMED_VALUE_FLOAT_FRAME, EncState, encode_named_value_floats
from gyrod.mavlink import dialect as mav
from gyrod.outputs.mavout import MavlinkSink, SinkState
from gyrod.samples import SampleFlag

GYRO = int(mav.HighresImuUpdated.gyro())
TEMP = int(mav.HighresImuUpdated.TEMPERATURE)
KEY = bytes(range(3, 35))
#: the daemon's diagnostics names (gyrod.daemon._send_diagnostics)
DIAG = ("in_errors", "model_src", "bias_x", "bias_y", "bias_z", "alpha_x", "alpha_y", "alpha_z",
        "still_x", "still_y", "still_z", "vib_hz_x", "vib_hz_y", "vib_hz_z")
F32_MAX = float(np.finfo(np.float32).max)
#: float64 values around float32's edges: the last that rounds to FLT_MAX, the first that overflows
F32_LAST = F32_MAX + 2.0**103 - 2.0**75
F32_OVER = F32_MAX + 2.0**103


def _rx() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _url(rx: socket.socket) -> str:
    return f"udpout:127.0.0.1:{rx.getsockname()[1]}"


def _datagrams(sock: socket.socket, timeout_s: float = 0.3) -> list[bytes]:
    got: list[bytes] = []
    sock.settimeout(timeout_s)
    while True:
        try:
            got.append(sock.recv(65536))
        except (TimeoutError, BlockingIOError):  # BlockingIOError: timeout 0
            return got


def _ref_encoder(sysid: int, compid: int, key: bytes | None, link_id: int, ts: int) -> Any:
    ref = mav.common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        ref.signing.secret_key, ref.signing.sign_outgoing, ref.signing.link_id = key, True, link_id
        ref.signing.timestamp = ts
    return ref


def _ref_named(ref: Any, items: list[tuple[str, float]], ms: int) -> bytes:
    """pymavlink's frames of the items one after another, each as the old per-name
    send_named_float packed it (a value that is not finite as NaN; a value pymavlink refuses
    skipped, its state untouched)."""
    out = b""
    for name, v in items:
        v = float(v) if math.isfinite(v) else math.nan
        try:
            frame = ref.named_value_float_encode(ms & 0xFFFFFFFF, name.encode(), v).pack(ref)
        except (OverflowError, struct.error):
            continue
        ref.seq = (ref.seq + 1) % 256
        out += frame
    return out


def _values(rng: np.random.Generator, k: int) -> list[float]:
    """Values with the cases that matter: NaN of either sign, inf, float32 rounding, subnormals."""
    specials = [math.nan, -math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-45, 1e-40, F32_LAST, -F32_LAST,
                1.0 + 2.0**-24, 1.0 + 3 * 2.0**-25, 16777217.0, 3]
    vals: list[float] = []
    for _ in range(k):
        u = rng.random()
        if u < 0.3:
            vals.append(specials[int(rng.integers(len(specials)))])
        elif u < 0.6:
            vals.append(float(rng.normal(0.0, 1.0)))
        else:
            vals.append(float(rng.normal(0.0, 1.0) * 10.0 ** rng.integers(-30, 30)))
    return vals


@pytest.mark.parametrize("signed", [False, True])
def test_datagrams_equal_pymavlinks_encoding_interleaved_with_highres_and_heartbeats(signed: bool) -> None:
    """Every datagram equals what one pymavlink encoder alone would have packed, in order:
    the named-float kernel, the HIGHRES_IMU kernel and pymavlink's rare messages number one
    sequence (past several wraps) and share one signing timestamp."""
    rng = np.random.default_rng(21 + signed)
    key = KEY if signed else None
    rx = _rx()
    try:
        sink = MavlinkSink(_url(rx), 9, 201, 1, frames_per_datagram=4, signing_key=key, link_id=3,
                           named_float_max_hz=0.0)
        ref = _ref_encoder(9, 201, key, 3, int(sink._hi.state[EncState.SIGN_TS]))
        want: list[bytes] = []
        got: list[bytes] = []
        pool = [*DIAG, "q_scale_zz", "x", "0123456789"]
        for step in range(150):
            n = int(rng.integers(1, 6))
            t = 5_000 + 2_500 * (np.arange(n, dtype=np.int64) + 10 * step)
            r = rng.normal(0.0, 0.3, (n, 3))
            temp = rng.normal(30.0, 1.0, n)
            assert sink.send_samples(t, r, temp, np.full(n, int(SampleFlag.TEMP_VALID), np.uint32)) == n
            frames = []
            for i in range(n):
                frames.append(ref.highres_imu_encode(int(t[i]), 0, 0, 0, *map(float, r[i]), 0, 0, 0, 0, 0, 0,
                                                     float(temp[i]), GYRO | TEMP, 1).pack(ref))
                ref.seq = (ref.seq + 1) % 256
            want.extend(b"".join(frames[a : a + 4]) for a in range(0, n, 4))
            if step % 5 == 0:
                assert sink.send_heartbeat(SinkState.ACTIVE)
                want.append(ref.heartbeat_encode(40, 8, 0, 0, int(SinkState.ACTIVE.value)).pack(ref))
                ref.seq = (ref.seq + 1) % 256
            k = int(rng.integers(1, len(pool) + 1))
            names = [pool[i] for i in rng.permutation(len(pool))[:k]] if step % 3 else list(DIAG)
            values = dict(zip(names, _values(rng, len(names)), strict=True))
            ms = int(rng.choice([step * 100, 2**32 - 50 + step, 2**40 + step, -step]))
            assert sink.send_named_floats(values, ms) == len(values)
            want.append(_ref_named(ref, list(values.items()), ms))
            if step % 7 == 0:  # one value on its own, the old call
                assert sink.send_named_float("bias_y", -0.5, ms)
                want.append(_ref_named(ref, [("bias_y", -0.5)], ms))
            got.extend(_datagrams(rx, 0.01))  # as they come: the receive buffer is not the test
        got.extend(_datagrams(rx))
        assert sink.counters.dropped == 0 and sink.counters.unencodable == 0
        assert sink._hi.seq == ref.seq
        if signed:
            assert sink._hi.timestamp == ref.signing.timestamp
        sink.close()
    finally:
        rx.close()
    assert len(got) == len(want)
    for i, (g, w) in enumerate(zip(got, want, strict=True)):
        assert g == w, i


@pytest.mark.parametrize("signed", [False, True])
def test_one_datagram_holds_every_value_and_pymavlink_parses_them_all(signed: bool) -> None:
    rng = np.random.default_rng(5)
    values = {name: float(v) for name, v in zip(DIAG, rng.normal(0.0, 2.0, len(DIAG)), strict=True)}
    values["vib_hz_y"] = math.inf  # not finite: NaN
    values["vib_hz_z"] = math.nan
    values["in_errors"] = 12  # an int, as a caller may pass one
    rx = _rx()
    try:
        sink = MavlinkSink(_url(rx), 4, 200, signing_key=KEY if signed else None, link_id=1)
        assert sink.send_named_floats(values, 123_456) == len(DIAG)
        grams = _datagrams(rx)
        c = sink.counters
        assert (c.sent, c.datagrams, c.dropped, c.rate_limited) == (len(DIAG), 1, 0, 0)
        assert c.bytes_sent == len(grams[0])
        sink.close()
    finally:
        rx.close()
    assert len(grams) == 1
    parser = mav.common.MAVLink(None)
    if signed:
        parser.signing.secret_key = KEY
    msgs = parser.parse_buffer(grams[0])
    assert msgs is not None and [m.get_type() for m in msgs] == ["NAMED_VALUE_FLOAT"] * len(DIAG)
    assert parser.total_receive_errors == 0
    if signed:
        assert parser.signing.goodsig_count == len(DIAG) and parser.signing.badsig_count == 0
    seqs = [m.get_seq() for m in msgs]
    assert seqs == [(seqs[0] + i) % 256 for i in range(len(DIAG))]
    assert all(m.get_srcSystem() == 4 and m.get_srcComponent() == 200 and m.time_boot_ms == 123_456 for m in msgs)
    assert [m.name for m in msgs] == list(DIAG)
    for m, v in zip(msgs, values.values(), strict=True):
        if math.isfinite(v):
            assert m.value == float(np.float32(v))
        else:
            assert math.isnan(m.value)


def _old_rate_limit(last: dict[str, float], names: list[str], now: float, min_interval: float) -> list[str]:
    """The names the old per-name send_named_float sent, in order, and its table updated."""
    sent = []
    for name in names:
        t = last.get(name)
        if t is not None and now - t < min_interval - 1e-6:
            continue
        last[name] = now
        sent.append(name)
    return sent


def test_rate_limit_per_name_as_the_old_per_name_calls() -> None:
    """Random name sets, single names and times: each call sends exactly the names the old
    per-name calls would have sent, counts the others, and the datagram holds just those."""
    rng = np.random.default_rng(17)
    now = [50.0]
    pool = ["a", "b", "c", "d", "e", "f", "g"]
    rx = _rx()
    try:
        sink = MavlinkSink(_url(rx), named_float_max_hz=10.0, clock=lambda: now[0])
        last: dict[str, float] = {}
        limited = 0
        parser = mav.common.MAVLink(None)
        for step in range(300):
            now[0] += float(rng.choice([0.0, 0.03, 0.05, 0.0999995, 0.1, 0.1000005, 0.2]))
            if rng.random() < 0.4:  # the same set again (the daemon's case), or a new one
                names = pool[:5]
            else:
                names = [pool[i] for i in rng.permutation(len(pool))[: int(rng.integers(1, len(pool) + 1))]]
            values = {n: float(step) for n in names}
            if len(names) == 1 and rng.random() < 0.5:
                n_sent = int(sink.send_named_float(names[0], float(step), step))
            else:
                n_sent = sink.send_named_floats(values, step)
            want = _old_rate_limit(last, names, now[0], 0.1)
            limited += len(names) - len(want)
            assert n_sent == len(want), step
            assert sink.counters.rate_limited == limited
            if want:
                rx.settimeout(2.0)
                msgs = parser.parse_buffer(rx.recv(65536))
                assert [m.name for m in msgs] == want, step
            assert _datagrams(rx, 0.0) == [], step  # one datagram a call, none for nothing sent
        assert limited > 50 and sink.counters.sent > 300  # both sides exercised
        sink.close()
    finally:
        rx.close()


@pytest.mark.parametrize("bad", ["elevenchars", "", "bïas_x", "tab\u00a0"])
def test_a_bad_name_raises_before_anything_is_sent(bad: str) -> None:
    rx = _rx()
    try:
        sink = MavlinkSink(_url(rx), named_float_max_hz=0.0)
        for _ in range(2):  # not cached as valid after the first refusal
            with pytest.raises(ConfigError, match="must be 1-10 ASCII characters"):
                sink.send_named_floats({"bias_x": 1.0, bad: 2.0}, 0)
            with pytest.raises(ConfigError):
                sink.send_named_float(bad, 1.0, 0)
        assert sink.counters.sent == 0 and sink.counters.datagrams == 0
        assert sink.send_named_floats({"bias_x": 1.0}, 0) == 1
        assert sink.send_named_floats({}, 0) == 0
        assert sink.counters.datagrams == 1
        sink.close()
    finally:
        rx.close()


@pytest.mark.parametrize("signed", [False, True])
def test_a_value_beyond_float32_is_dropped_and_counted_the_rest_sent(signed: bool) -> None:
    """pymavlink refuses a finite value beyond float32 (OverflowError); the sink drops that
    value, counts it, and sends the others in the same one datagram, numbered as pymavlink
    numbers them without it."""
    key = KEY if signed else None
    values = {"a": 1.0, "b": F32_OVER, "c": F32_LAST, "d": -1e39, "e": math.nan, "f": -F32_OVER, "z": 5.0}
    rx = _rx()
    try:
        sink = MavlinkSink(_url(rx), 2, 200, signing_key=key, named_float_max_hz=0.0)
        ref = _ref_encoder(2, 200, key, 0, int(sink._hi.state[EncState.SIGN_TS]))
        assert sink.send_named_floats(values, 77) == 4
        assert sink.counters.unencodable == 3 and sink.counters.sent == 4 and sink.counters.datagrams == 1
        want = _ref_named(ref, list(values.items()), 77)
        assert sink.send_named_floats({"g": F32_OVER}, 78) == 0  # nothing left to send: no datagram
        assert sink.send_named_floats({"h": 2.0}, 79) == 1
        want2 = _ref_named(ref, [("h", 2.0)], 79)
        grams = _datagrams(rx)
        assert sink.counters.unencodable == 4 and sink.counters.datagrams == 2
        sink.close()
    finally:
        rx.close()
    assert grams == [want, want2]
    assert [m.name for m in mav.common.MAVLink(None).parse_buffer(want)] == ["a", "c", "e", "z"]


def test_a_failed_send_drops_all_of_the_datagrams_values() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now: ICMP port unreachable -> ECONNREFUSED
    with MavlinkSink(f"udpout:127.0.0.1:{port}", named_float_max_hz=0.0) as sink:
        results = []
        for k in range(20):
            results.append(sink.send_named_floats(dict.fromkeys(DIAG, float(k)), k))
            time.sleep(0.002)
        c = sink.counters
        assert set(results) <= {0, len(DIAG)} and 0 in results
        assert c.dropped == len(DIAG) * results.count(0)
        assert c.sent == sum(results) and c.sent + c.dropped == 20 * len(DIAG)
        assert c.datagrams == results.count(len(DIAG))


def test_the_kernel_refuses_short_buffers_and_bad_name_arrays() -> None:
    hot = HighresImuEncoder()
    names = named_float_names(["a", "b"])
    vals = np.array([1.0, 2.0])

    def call(nm: np.ndarray, out: np.ndarray) -> int:
        return int(encode_named_value_floats(nm, vals, 0, hot.ids, hot.key, 0, 0, hot.state, out, hot.scratch,
                                             hot.w))

    room = np.zeros(2 * MAX_NAMED_VALUE_FLOAT_FRAME, np.uint8)
    assert call(names, np.zeros(2 * MAX_NAMED_VALUE_FLOAT_FRAME - 1, np.uint8)) == -1
    assert call(names[:1].copy(), room) == -1  # fewer names than values
    assert call(np.zeros((2, 9), np.uint8), room) == -1  # not 10 bytes a name
    assert hot.seq == 0
    assert call(names, room) > 0 and hot.seq == 2
    with pytest.raises(ValueError):
        named_float_names(["x" * 11])
