"""The compiled MAVLink kernels (gyrod.hotpath.mavlink_kernel, gyrod.hotpath.crypto) against
pymavlink and gyrod's Python MAVLink paths, bit for bit.

References: hashlib (SHA-256), pymavlink's x25crc, pymavlink's ``MAVLink`` encoder as
``gyrod.outputs.mavout.encode_highres_imu`` drives it (same sequence, ids and signing
timestamp; bytes compared), pymavlink's parser with a key (signatures accepted), and for the
input path ``MavlinkDriver.feed``'s chain (SignatureGuard, pymavlink's robust parser,
MessageSorter), ``TlogReader`` on the real ArduSub logs and on fuzzed tlogs, and a real
MavlinkDriver receiving the fuzz as datagrams over UDP on 127.0.0.1.
"""

from __future__ import annotations

import hashlib
import math
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from gyrod.drivers.mavlink_in import ImuMessage, ImuSource, MavlinkCounters, MavlinkDriver, MessageSorter, RawImuUnits
from gyrod.errors import ConfigError
from gyrod.hotpath.crypto import padded_len, sha256_into, x25_crc
from gyrod.hotpath.mavlink_host import HighresImuEncoder, RawImuParser, dialect_tables, read_tlog_raw_imu
from gyrod.hotpath.mavlink_kernel import (
    CARRY_BYTES,
    N_MAV_COUNTERS,
    N_PARSE_STATE,
    SCRATCH_BYTES,
    MavCounter,
    ParseMode,
    ParseState,
    parse_mavlink_chunks,
)
from gyrod.lab.hotpath_fuzz import mavlink_stream, pieces, random_block, split_points
from gyrod.mavlink import dialect as mav
from gyrod.mavlink.signing import EPOCH_2015_S, SignatureGuard, now_timestamp
from gyrod.outputs.mavout import MavlinkSink, encode_highres_imu
from gyrod.replay.tlog import TlogReader
from gyrod.samples import SampleBlock

KEY = bytes(range(7, 39))
WRONG_KEY = bytes(32)
#: the MavlinkCounters fields the parser reproduces
COUNTED = ("messages", "imu_samples", "bad_data", "other_messages", "wrong_source", "out_of_order",
           "bytes_received", "unsigned", "bad_signature", "replayed")


def _same_block(a: SampleBlock, b: SampleBlock) -> None:
    assert len(a) == len(b)
    for name in ("t_us", "seq", "flags"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.rate_rad_s.view(np.uint64), b.rate_rad_s.view(np.uint64), err_msg="rate")
    np.testing.assert_array_equal(a.temp_c.view(np.uint64), b.temp_c.view(np.uint64), err_msg="temp_c")


# ------------------------------------------------------------------ SHA-256 and CRC


def test_sha256_matches_hashlib_for_every_length_to_400_bytes() -> None:
    rng = np.random.default_rng(1)
    buf = np.zeros(padded_len(400), np.uint8)
    w = np.zeros(64, np.int64)
    out = np.zeros(32, np.uint8)
    for n in range(401):
        msg = rng.integers(0, 256, n, dtype=np.uint8)
        buf[:n] = msg
        sha256_into(buf, n, w, out, 0, 32)
        assert out.tobytes() == hashlib.sha256(msg.tobytes()).digest(), n


def test_sha256_of_the_fips_example() -> None:
    buf = np.zeros(64, np.uint8)
    buf[:3] = np.frombuffer(b"abc", np.uint8)
    out = np.zeros(32, np.uint8)
    sha256_into(buf, 3, np.zeros(64, np.int64), out, 0, 32)
    assert out.tobytes().hex() == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_x25_matches_pymavlink() -> None:
    rng = np.random.default_rng(2)
    for n in range(0, 300, 7):
        msg = rng.integers(0, 256, n, dtype=np.uint8)
        extra = int(rng.integers(0, 256))
        assert x25_crc(msg, 0, n, extra) == mav.common.x25crc(msg.tobytes() + bytes([extra])).crc
        k = n // 3  # a range inside the buffer
        assert x25_crc(msg, k, n, extra) == mav.common.x25crc(msg[k:].tobytes() + bytes([extra])).crc


# ------------------------------------------------------------------ HIGHRES_IMU encoder


def _pymavlink_encoder(sysid: int, compid: int, seq: int, key: bytes | None, link_id: int, ts: int) -> object:
    enc = mav.common.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.seq = seq
    if key is not None:
        enc.signing.secret_key = key
        enc.signing.sign_outgoing = True
        enc.signing.link_id = link_id
        enc.signing.timestamp = ts
    return enc


@pytest.mark.parametrize("signed", [False, True])
def test_encoder_matches_pymavlink_bytes(signed: bool) -> None:
    """Blocks of 1..300 samples with NaN, inf, -0.0, subnormals, float32 rounding cases,
    missing and invalid temperatures, sequence wrap, ids and a large signing timestamp."""
    rng = np.random.default_rng(10 + signed)
    key = KEY if signed else None
    ts0 = 2**47 + 12345
    enc = _pymavlink_encoder(11, 200, 250, key, 7, ts0)
    hot = HighresImuEncoder(11, 200, 3, signing_key=key, link_id=7, timestamp=ts0, seq=250)
    frames = 0
    for n in [1, 2, 7, 8, 9, 31, 300, 1, 64] * 4:
        t, r, tc, flags = random_block(rng, n)
        valid = (flags & 0x80) != 0
        if rng.random() < 0.3:
            a, ea = encode_highres_imu(enc, t, r, None, None, imu_id=3)
            b, eb = hot.encode(t, r)
        else:
            a, ea = encode_highres_imu(enc, t, r, tc, valid, imu_id=3)
            b, eb = hot.encode(t, r, tc, valid)
        assert a == b
        np.testing.assert_array_equal(ea, eb)
        assert hot.seq == enc.seq  # type: ignore[attr-defined]
        if signed:
            assert hot.timestamp == enc.signing.timestamp  # type: ignore[attr-defined]
        frames += n
    assert frames > 1500


def test_signed_frames_pass_pymavlinks_signature_check() -> None:
    hot = HighresImuEncoder(1, 200, 0, signing_key=KEY, link_id=2, timestamp=now_timestamp())
    t, r, tc, flags = random_block(np.random.default_rng(4), 50)
    data, _ = hot.encode(t, r, tc, (flags & 0x80) != 0)
    rx = mav.common.MAVLink(None)
    rx.signing.secret_key = KEY
    msgs = rx.parse_buffer(data)
    assert msgs is not None and [m.get_type() for m in msgs] == ["HIGHRES_IMU"] * 50
    assert rx.signing.goodsig_count == 50 and rx.signing.badsig_count == 0
    assert [m.time_usec for m in msgs] == t.tolist()


@pytest.mark.parametrize("bad", ["negative_time", "float32_overflow"])
def test_encoder_refuses_what_pymavlink_refuses_with_the_same_state(bad: str) -> None:
    t, r, tc, flags = random_block(np.random.default_rng(6), 20)
    r[np.abs(r) > 1e30] = 0.0
    if bad == "negative_time":
        t[13] = -5
    else:
        r[13, 1] = 1e39
    enc = _pymavlink_encoder(1, 200, 0, KEY, 0, 1000)
    hot = HighresImuEncoder(1, 200, 0, signing_key=KEY, link_id=0, timestamp=1000)
    with pytest.raises((struct.error, OverflowError)):
        encode_highres_imu(enc, t, r, tc, None)
    with pytest.raises(ValueError, match="sample 13"):
        hot.encode(t, r, tc, None)
    assert (hot.seq, hot.timestamp) == (enc.seq, enc.signing.timestamp) == (13, 1013)  # type: ignore[attr-defined]


def test_encoder_bytes_equal_what_the_mavlink_sink_sends_over_udp() -> None:
    """MavlinkSink over a real UDP socket on 127.0.0.1: its datagrams are the kernel's frames."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    sink = MavlinkSink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", system_id=3, component_id=201, imu_id=2,
                       frames_per_datagram=4)
    hot = HighresImuEncoder(3, 201, 2)
    rng = np.random.default_rng(8)
    try:
        for n in (5, 40, 3):
            t, r, tc, flags = random_block(rng, n)
            r[np.abs(r) > 1e30] = 0.0
            assert sink.send_samples(t, r, tc, flags) == n
            got = b"".join(rx.recv(65536) for _ in range(math.ceil(n / 4)))
            want, _ = hot.encode(t, r, tc, (flags & 0x80) != 0)
            assert got == want
    finally:
        sink.close()
        rx.close()


# ------------------------------------------------------------------ RAW_IMU parser: references


def _reference(chunks: list[bytes], source: ImuSource, *, datagram: bool, key: bytes | None = None,
               allow_unsigned: bool = False, guard_ts: int = 0
               ) -> tuple[SampleBlock, MavlinkCounters, SignatureGuard | None]:
    """MavlinkDriver.feed's chain from its public parts, chunk by chunk: SignatureGuard (with
    a key), pymavlink's robust parser (the mavutil dialect), MessageSorter."""
    parser = mav.mavutil.mavlink.MAVLink(None)
    parser.robust_parsing = True
    counters = MavlinkCounters()
    sorter = MessageSorter(source, counters)
    guard = None
    if key is not None:
        guard = SignatureGuard(key, allow_unsigned=allow_unsigned, clock=lambda: EPOCH_2015_S + guard_ts / 1e5)
    for chunk in chunks:
        counters.bytes_received += len(chunk)
        data = chunk
        if guard is not None:
            data = guard.filter(chunk, datagram=datagram)
            g = guard.counters
            counters.unsigned, counters.bad_signature, counters.replayed = g.unsigned, g.bad_signature, g.replayed
            if not data:
                continue
        for m in parser.parse_buffer(data) or ():
            sorter.add(m)
    return sorter.take_block(), counters, guard


def _compare(chunks: list[bytes], source: ImuSource, *, datagram: bool, key: bytes | None = None,
             allow_unsigned: bool = False, guard_ts: int = 0, per_call: int = 5) -> dict[str, int]:
    ref, c, guard = _reference(chunks, source, datagram=datagram, key=key, allow_unsigned=allow_unsigned,
                               guard_ts=guard_ts)
    hot = RawImuParser(source, signing_key=key, allow_unsigned=allow_unsigned,
                       guard_timestamp=guard.timestamp if guard else 0)
    for k in range(0, len(chunks), per_call):  # several chunks per kernel call, as one wake-up
        hot.feed_chunks(chunks[k : k + per_call], datagram=datagram)
    _same_block(ref, hot.take_block())
    got = hot.counters()
    assert {f: getattr(c, f) for f in COUNTED} == {f: got[f] for f in COUNTED}
    if guard is not None:
        assert (guard.counters.accepted, guard.counters.junk_bytes) == (got["accepted"], got["guard_junk_bytes"])
    assert got["time_overflow"] == 0 and got["streams_full"] == 0
    return got


def _tlog_records(path: Path) -> list[bytes]:
    """The frames of an aligned tlog (8-byte timestamp, then a frame of its declared length)."""
    data = path.read_bytes()
    frames: list[bytes] = []
    i = 0
    while i < len(data):
        f = i + 8
        plen = data[f + 1]
        n = (12 + plen + (13 if data[f + 2] & 1 else 0)) if data[f] == 0xFD else 8 + plen
        assert data[f] in (0xFD, 0xFE)
        frames.append(data[f : f + n])
        i = f + n
    assert i == len(data)
    return frames


# ------------------------------------------------------------------ RAW_IMU parser: real logs


@pytest.mark.parametrize("name", ["small.tlog", "corrupt_2023-04-18.tlog"])
def test_real_tlogs_as_the_tlog_reader_reads_them(shared_data: Path, name: str) -> None:
    path = shared_data / "ardusub" / name
    reader = TlogReader(path, ImuSource())
    ref = SampleBlock.concat(list(reader))
    block, c = read_tlog_raw_imu(path, ImuSource(), rows_per_call=100)
    _same_block(ref, block)
    assert {f: getattr(reader.counters, f) for f in COUNTED[:6]} == {f: c[f] for f in COUNTED[:6]}
    expected_bad = {"small.tlog": 4, "corrupt_2023-04-18.tlog": 1967}[name]
    assert c["bad_data"] == expected_bad and c["imu_samples"] == {"small.tlog": 528}.get(name, 627)


@pytest.mark.parametrize("name", ["small.tlog", "corrupt_2023-04-18.tlog"])
def test_real_tlog_frames_as_a_live_link_delivers_them(shared_data: Path, name: str) -> None:
    """The logs' frames as one datagram each, and as a byte stream cut at random."""
    frames = _tlog_records(shared_data / "ardusub" / name)
    got = _compare(frames, ImuSource(), datagram=True, per_call=16)
    assert got["imu_samples"] > 500 and got["bad_data"] > 0
    stream = b"".join(frames[:8000])
    _compare(pieces(stream, split_points(np.random.default_rng(3), len(stream))), ImuSource(), datagram=False)


# ------------------------------------------------------------------ RAW_IMU parser: fuzz


@pytest.mark.parametrize("datagram", [True, False])
def test_fuzz_unsigned(datagram: bool) -> None:
    rng = np.random.default_rng(40 + datagram)
    items = mavlink_stream(rng, 6000)
    chunks = items if datagram else pieces(b"".join(items), split_points(rng, sum(map(len, items))))
    got = _compare(chunks, ImuSource(), datagram=datagram)
    assert min(got["bad_data"], got["wrong_source"], got["out_of_order"], got["other_messages"]) > 0, got


@pytest.mark.parametrize(("datagram", "allow_unsigned"), [(True, False), (True, True), (False, False)])
def test_fuzz_signed(datagram: bool, allow_unsigned: bool) -> None:
    """Right key, wrong key (with a timestamp far ahead on a genuine stream: no lock-out),
    a stale new stream, unsigned frames, replays, damage."""
    rng = np.random.default_rng(50 + 2 * datagram + allow_unsigned)
    ts = now_timestamp()
    items = mavlink_stream(rng, 5000, key=KEY, wrong_key=WRONG_KEY, sign_ts0=ts + 100_000)
    chunks = items if datagram else pieces(b"".join(items), split_points(rng, sum(map(len, items))))
    got = _compare(chunks, ImuSource(), datagram=datagram, key=KEY, allow_unsigned=allow_unsigned, guard_ts=ts)
    assert min(got["unsigned"], got["bad_signature"], got["replayed"], got["imu_samples"]) > 0, got


@pytest.mark.parametrize("source", [
    ImuSource(system_id=1, component_id=1),
    ImuSource(system_id=7),
    ImuSource(instance=1),
    ImuSource(raw_units=RawImuUnits.COUNTS, counts_to_rad_s=1.234e-4),
])
def test_fuzz_source_selection_and_units(source: ImuSource) -> None:
    rng = np.random.default_rng(60)
    items = mavlink_stream(rng, 2500)
    got = _compare(items, source, datagram=True)
    assert got["imu_samples"] > 0 and got["wrong_source"] > 0


def _fuzz_tlog(rng: np.random.Generator, items: list[bytes], garbage: float, cut: float) -> bytes:
    t_us = 1_680_000_000_000_000
    out: list[bytes] = []
    for it in items:
        t_us += int(rng.integers(0, 20_000))
        ts = struct.pack(">Q", t_us)
        r = rng.random()
        if r < garbage:
            ts = rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
        elif r < garbage + cut:
            ts = ts[: int(rng.integers(0, 8))]
        out.append(ts + it)
    return b"".join(out)


@pytest.mark.parametrize(("garbage", "cut"), [(0.0, 0.0), (0.0, 0.02), (0.0005, 0.02), (0.02, 0.0)])
def test_fuzzed_tlogs_as_the_tlog_reader_reads_them(tmp_path: Path, garbage: float, cut: float) -> None:
    """Damaged frames; cut timestamps (the reader loses alignment and scans for a
    plausible timestamp); garbage timestamps (pymavlink may scan to the end of the file)."""
    rng = np.random.default_rng(int(garbage * 1e4) + int(cut * 1e3))
    path = tmp_path / "fuzz.tlog"
    path.write_bytes(_fuzz_tlog(rng, mavlink_stream(rng, 4000), garbage, cut))
    reader = TlogReader(path, ImuSource())
    ref = SampleBlock.concat(list(reader))
    block, c = read_tlog_raw_imu(path, ImuSource(), rows_per_call=37)
    _same_block(ref, block)
    assert {f: getattr(reader.counters, f) for f in COUNTED[:6]} == {f: c[f] for f in COUNTED[:6]}
    assert c["bad_data"] > 0
    if garbage == 0.0:
        assert c["messages"] > 2000  # read to the end, not stopped by a lost timestamp


# ------------------------------------------------------------------ RAW_IMU parser: a real UDP link


def _drive(drv: MavlinkDriver, items: list[bytes]) -> SampleBlock:
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = drv.local_address()
    blocks: list[SampleBlock] = []
    sent = 0
    try:
        for k in range(0, len(items), 100):
            for it in items[k : k + 100]:
                tx.sendto(it, addr)
                sent += len(it)
            deadline = time.monotonic() + 5.0
            while drv.counters.bytes_received < sent and time.monotonic() < deadline:
                blocks.append(drv.read_block(0.05))
    finally:
        tx.close()
    assert drv.counters.bytes_received == sent
    return SampleBlock.concat(blocks)


@pytest.mark.parametrize("key", [None, KEY])
def test_a_real_mavlink_driver_over_udp(key: bytes | None) -> None:
    """The fuzz as datagrams to a MavlinkDriver on 127.0.0.1: the kernel, fed the same
    datagrams, gives the driver's samples and counts."""
    rng = np.random.default_rng(70)
    ts = now_timestamp()
    items = mavlink_stream(rng, 2000, key=key, wrong_key=WRONG_KEY, sign_ts0=ts + 100_000)
    hot = RawImuParser(ImuSource(), signing_key=key, guard_timestamp=now_timestamp())
    drv = MavlinkDriver("udpin:127.0.0.1:0", ImuSource(), heartbeat_hz=0, signing_key=key, compiled=False)
    drv.open()
    try:
        block = _drive(drv, items)
    finally:
        drv.close()
    for k in range(0, len(items), 9):
        hot.feed_chunks(items[k : k + 9], datagram=True)
    _same_block(block, hot.take_block())
    got = hot.counters()
    assert {f: getattr(drv.counters, f) for f in COUNTED} == {f: got[f] for f in COUNTED}
    assert got["imu_samples"] > 500


@pytest.mark.parametrize("key", [None, KEY])
def test_the_daemons_driver_reads_with_the_compiled_parser_what_pymavlink_reads(key: bytes | None) -> None:
    """The same fuzz over UDP to two MavlinkDrivers, the default one (the compiled parser
    wired in) and one on pymavlink's chain: the same samples, bit for bit, and counts."""
    rng = np.random.default_rng(71)
    ts = now_timestamp()
    items = mavlink_stream(rng, 2000, key=key, wrong_key=WRONG_KEY, sign_ts0=ts + 100_000)
    got: list[tuple[SampleBlock, MavlinkCounters]] = []
    for compiled in (False, True):
        drv = MavlinkDriver("udpin:127.0.0.1:0", ImuSource(), heartbeat_hz=0, signing_key=key, compiled=compiled)
        assert drv.compiled is compiled
        drv.open()
        try:
            got.append((_drive(drv, items), drv.counters))
        finally:
            drv.close()
    (ref, c_ref), (hot, c_hot) = got
    _same_block(ref, hot)
    assert asdict(c_ref) == asdict(c_hot)
    assert c_hot.imu_samples > 500 and c_hot.out_of_order > 0 and c_hot.wrong_source > 0
    if key is None:
        assert c_hot.bad_data > 0  # the fuzz's damaged frames
    else:
        assert c_hot.bad_signature > 0 and c_hot.unsigned > 0 and c_hot.replayed > 0  # the guard took them


def test_a_tap_keeps_pymavlinks_chain_and_other_messages_keep_it_too() -> None:
    """The recorder's tap needs every good message's bytes, which only pymavlink hands over;
    SCALED_IMU and a subset of axes are not in the compiled parser."""
    drv = MavlinkDriver("udpin:127.0.0.1:0", ImuSource(), heartbeat_hz=0)
    assert drv.compiled
    drv.tap = lambda data: None
    assert not drv.compiled
    assert not MavlinkDriver("udpin:127.0.0.1:0", ImuSource(axes=(2,)), heartbeat_hz=0).compiled
    assert not MavlinkDriver("udpin:127.0.0.1:0", ImuSource(message=ImuMessage.SCALED_IMU), heartbeat_hz=0).compiled
    fed = MavlinkDriver("udpin:127.0.0.1:0", ImuSource(), heartbeat_hz=0)
    fed.feed(_raw_imu_at(100), datagram=True)
    assert len(fed.take_block()) == 1
    with pytest.raises(ConfigError):
        fed.tap = lambda data: None  # too late: bytes went through the compiled parser


# ------------------------------------------------------------------ RAW_IMU parser: edges


def _raw_imu_at(time_usec: int) -> bytes:
    enc = mav.mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return bytes(enc.raw_imu_encode(time_usec, 0, 0, 0, 10, 20, 30, 0, 0, 0, 0, 500).pack(enc))


def test_time_beyond_int64_is_dropped_and_counted_where_python_raises() -> None:
    frames = [_raw_imu_at(t) for t in (100, 2**63 + 5, 200)]
    with pytest.raises(OverflowError):
        _reference(frames, ImuSource(), datagram=True)
    hot = RawImuParser(ImuSource())
    hot.feed_chunks(frames, datagram=True)
    assert hot.take_block().t_us.tolist() == [100, 200]
    assert hot.counters()["time_overflow"] == 1


def test_a_full_stream_table_rejects_and_counts() -> None:
    crc = dialect_tables()
    src = np.array([-1, -1, 0], np.int64)
    state = np.zeros(N_PARSE_STATE, np.int64)
    state[ParseState.EXPECTED] = 8
    state[ParseState.GUARD_TS] = 1000
    counts = np.zeros(N_MAV_COUNTERS, np.int64)
    frames = []
    for sysid in (1, 2, 3):
        enc = mav.mavutil.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.timestamp = KEY, True, 5000
        frames.append(bytes(enc.raw_imu_encode(sysid, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0).pack(enc)))
    joined = b"".join(frames)
    work = np.zeros(CARRY_BYTES + len(joined), np.uint8)
    work[: len(joined)] = np.frombuffer(joined, np.uint8)
    ends = np.cumsum([len(f) for f in frames]).astype(np.int64)
    rows = 64
    n = parse_mavlink_chunks(work, len(joined), ends, int(ParseMode.VERIFY | ParseMode.DATAGRAM), state, crc, src,
                             1e-3, np.frombuffer(KEY, np.uint8).copy(), np.zeros((2, 2), np.int64),
                             np.zeros(SCRATCH_BYTES, np.uint8), np.zeros(64, np.int64), np.zeros(32, np.uint8),
                             np.zeros(rows, np.int64), np.zeros((rows, 3)), np.zeros(rows), np.zeros(rows, np.uint32),
                             counts)
    assert n == 2
    assert counts[MavCounter.STREAMS_FULL] == 1 and counts[MavCounter.ACCEPTED] == 2


def test_the_parser_refuses_too_few_output_rows_or_a_short_work_buffer() -> None:
    hot = RawImuParser(ImuSource())

    def call(work: np.ndarray, rows: int) -> int:
        return int(parse_mavlink_chunks(work, 100, np.array([100], np.int64), 0, hot.state, hot.crc_tab, hot.src,
                                        hot.scale, hot.key, hot.streams, hot.scratch, hot.w, hot.digest,
                                        np.zeros(rows, np.int64), np.zeros((rows, 3)), np.zeros(rows),
                                        np.zeros(rows, np.uint32), hot.counts))

    assert call(np.zeros(CARRY_BYTES, np.uint8), 100 // 8) == -1  # one row short
    assert call(np.zeros(99, np.uint8), 100) == -1  # the bytes do not fit
    assert not hot.counts.any() and not hot.state[ParseState.HELD]
    assert call(np.zeros(CARRY_BYTES, np.uint8), 100 // 8 + 1) == 0  # 100 zero bytes: one junk run
    assert hot.counts[MavCounter.BAD_DATA] == 1 and hot.counts[MavCounter.BYTES_RECEIVED] == 100


def test_the_layout_check_against_pymavlink_passes() -> None:
    tab = dialect_tables()
    mp: dict[int, Callable[..., object]] = mav.mavutil.mavlink.mavlink_map
    assert tab[27] == 144 and tab[105] == mp[105].crc_extra  # type: ignore[attr-defined]
    assert int((tab >= 0).sum()) == len(mp)


def test_one_compiled_signature_per_kernel() -> None:
    """The host classes hand every kernel the same array types (writable, C-contiguous), so
    each compiles once (the tests above, in any order, add no second signature)."""
    from gyrod.hotpath import mavlink_kernel as k

    for fn in (k.encode_highres_imu_block, k.encode_named_value_floats, k.parse_mavlink_chunks, k.parse_tlog,
               k.tlog_index_offsets):
        assert len(fn.signatures) <= 1, (fn, fn.signatures)


def test_a_reopen_drops_the_unfinished_frame_as_a_new_pymavlink_parser_does() -> None:
    """Half a frame, then the link reopens (a new pymavlink parser on the driver's side): the
    next frame parses whole, where the held half would have eaten into it."""
    first, second = _raw_imu_at(100), _raw_imu_at(200)
    ref, c, _ = _reference([second], ImuSource(), datagram=False)  # what a fresh parser gives
    hot = RawImuParser(ImuSource())
    hot.feed(first[:10])
    hot.reset_framing()
    hot.feed(second)
    _same_block(ref, hot.take_block())
    assert hot.counters()["bad_data"] == c.bad_data == 0
    kept = RawImuParser(ImuSource())  # without the reset the two pieces are one stream
    kept.feed(first[:10])
    kept.feed(second)
    assert kept.take_block().t_us.tolist() != [200]
