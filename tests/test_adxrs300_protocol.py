"""ADXRS300 sampler protocol: encoder, CRC, ADC model, parsers, stream decoder, golden files,
property tests and a seeded long random run."""

from __future__ import annotations

import binascii
import functools
import json
import operator
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from adxrs300_reference import parse_binary_scan
from hypothesis import given, settings
from hypothesis import strategies as st

from gyrod.drivers.adxrs300 import (
    FRAME_LEN,
    MAX_ASCII_LINE,
    AdcModel,
    DecoderCounters,
    StreamDecoder,
    TempModel,
    WireFormat,
    crc16_ccitt_false,
    crc16_rows,
    encode_ascii,
    encode_binary,
    encode_binary_many,
    parse_ascii,
    parse_binary,
)
from gyrod.samples import SampleBlock, SampleFlag

GOLDEN = Path(__file__).resolve().parent / "golden" / "serial"
TV = int(SampleFlag.TEMP_VALID)


def frame(seq: int, t_us: int = 0, counts: tuple[int, int, int] = (2048, 2048, 2048)) -> bytes:
    return encode_binary(seq, t_us, counts, 2048)


def line(seq: int, t_us: int = 0, counts: tuple[int, int, int] = (2048, 2048, 2048)) -> bytes:
    return encode_ascii(seq, t_us, counts, 2048)


ENCODERS = {WireFormat.BINARY: frame, WireFormat.ASCII: line}


def decode(data: bytes, fmt: WireFormat = WireFormat.BINARY) -> tuple[SampleBlock, DecoderCounters]:
    d = StreamDecoder(fmt)
    block = d.feed(data)
    return block, d.finish()


# ----------------------------------------------------------------------------- CRC, encoder


def test_crc_is_ccitt_false_check_value() -> None:
    # The catalogued check value of CRC-16/CCITT-FALSE over "123456789" is 0x29B1.
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    rows = np.frombuffer(b"123456789", np.uint8).reshape(1, 9)
    assert int(crc16_rows(rows)[0]) == 0x29B1


def test_vectorised_crc_matches_crc_hqx() -> None:
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 256, (500, 16), dtype=np.uint8)
    expect = [binascii.crc_hqx(r.tobytes(), 0xFFFF) for r in rows]
    assert crc16_rows(rows).tolist() == expect


def test_binary_frame_layout_and_worked_example() -> None:
    f = encode_binary(0x1234, 0x89ABCDEF, (2048, 1024, 3072), 2150)
    assert len(f) == FRAME_LEN
    sync, typ, ln, seq, t, x, y, z, temp, crc = struct.unpack("<HBBHIHHHHH", f)
    assert (sync, typ, ln, seq, t, x, y, z, temp) == (0x5AA5, 1, 14, 0x1234, 0x89ABCDEF, 2048, 1024, 3072, 2150)
    assert crc == binascii.crc_hqx(f[2:18], 0xFFFF)
    # The worked example in docs/serial-protocol.md.
    assert f.hex(" ") == "a5 5a 01 0e 34 12 ef cd ab 89 00 08 00 04 00 0c 66 08 2f f1"


def test_encoder_wraps_seq_and_time() -> None:
    assert encode_binary(65536 + 5, 2**32 + 7, (1, 2, 3), 4) == encode_binary(5, 7, (1, 2, 3), 4)
    assert encode_ascii(-1, -1, (1, 2, 3), 4).startswith(b"$GYR,65535,4294967295,")
    with pytest.raises(ValueError):
        encode_binary(0, 0, (70000, 0, 0), 0)
    with pytest.raises(ValueError):
        encode_ascii(0, 0, (0, 0, 0), -1)


def test_ascii_record_and_checksum_example() -> None:
    rec = encode_ascii(1, 2, (2048, 2048, 2048), 2048)
    assert rec == b"$GYR,1,2,2048,2048,2048,2048*4F\r\n"
    body = rec[1 : rec.index(b"*")]
    assert functools.reduce(operator.xor, body) == 0x4F


def test_batch_encoder_is_byte_identical() -> None:
    rng = np.random.default_rng(2)
    n = 300
    seq = rng.integers(0, 200000, n)
    t = rng.integers(0, 2**40, n)
    c = rng.integers(0, 4096, (n, 3))
    tc = rng.integers(0, 4096, n)
    one = b"".join(
        encode_binary(int(s), int(tt), cc.tolist(), int(k)) for s, tt, cc, k in zip(seq, t, c, tc, strict=True)
    )
    assert encode_binary_many(seq, t, c, tc) == one


# ----------------------------------------------------------------------------- ADC model


def test_adc_model_datasheet_values() -> None:
    m = AdcModel()
    lsb_dps = 5.0 / 4096 / 0.005  # 0.244140625 deg/s per count
    assert m.counts_to_rate(2048) == pytest.approx(0.0, abs=1e-15)
    assert m.counts_to_rate(2049) == pytest.approx(np.deg2rad(lsb_dps), rel=1e-12)
    assert m.counts_to_rate(0) == pytest.approx(np.deg2rad(-500.0), rel=1e-12)
    counts = np.arange(4096)
    np.testing.assert_array_equal(m.rate_to_counts(m.counts_to_rate(counts)), counts)
    assert m.rate_to_counts(np.deg2rad(1e4)) == 4095
    assert m.rate_to_counts(np.deg2rad(-1e4)) == 0
    tm = TempModel()
    assert tm.counts_to_temp_c(2048) == pytest.approx(25.0)
    assert tm.counts_to_temp_c(2048 + 100) == pytest.approx(25 + 100 * 5 / 4096 / 0.0084)
    assert tm.temp_c_to_counts(25.0) == 2048


def test_saturation_rule() -> None:
    m = AdcModel()
    # 300 deg/s is 1.5 V from null: counts 819.2 below, 3276.8 above.
    sat = m.saturated([0, 1, 818, 819, 820, 2048, 3276, 3277, 4094, 4095])
    # count 1 is -499.8 deg/s: saturated by the range rule, not the rail rule
    assert sat.tolist() == [True, True, True, True, False, False, False, True, True, True]
    wide = AdcModel(range_dps=1000.0, rail_margin_counts=2)
    assert wide.saturated([0, 2, 3, 4092, 4093, 4095]).tolist() == [1, 1, 0, 0, 1, 1]
    frames = b"".join(frame(k, 1000 * k, c) for k, c in enumerate([(2048, 0, 4095), (3400, 2048, 2048)]))
    block, counters = decode(frames)
    sx, sy, sz = SampleFlag.SATURATED_X, SampleFlag.SATURATED_Y, SampleFlag.SATURATED_Z
    assert block.flags.tolist() == [TV | sy | sz, TV | sx]
    assert counters.saturated == 2
    # the rate is left as converted
    assert block.rate_rad_s[0, 1] == pytest.approx(np.deg2rad(-500.0))


def test_bad_models_rejected() -> None:
    with pytest.raises(ValueError):
        AdcModel(bits=0)
    with pytest.raises(ValueError):
        AdcModel(rail_margin_counts=-1)
    with pytest.raises(ValueError):
        TempModel(v_per_k=0)


# ----------------------------------------------------------------------------- parsers


def test_parse_binary_leaves_incomplete_tail() -> None:
    f = frame(1)
    for k in range(FRAME_LEN):
        frames, consumed, c = parse_binary(frame(0) + f[:k])
        assert (len(frames), consumed, c.junk_bytes) == (1, FRAME_LEN, 0), k
    frames, consumed, c = parse_binary(b"\x00\x01\xa5")  # a lone A5 may start a sync
    assert (len(frames), consumed, c.junk_bytes) == (0, 2, 2)
    frames, consumed, c = parse_binary(b"\xa5\x5a\x02")  # header not visible yet
    assert consumed == 0 and c.bad_header == 0


def test_parse_binary_counts_each_defect() -> None:
    bad_type = bytearray(frame(1))
    bad_type[2] = 2
    bad_len = bytearray(frame(2))
    bad_len[3] = 15
    bad_crc = bytearray(frame(3))
    bad_crc[19] ^= 0x80
    data = b"xyz" + frame(0) + bad_type + bad_len + bad_crc + frame(4) + frame(5) + b"\xa5"
    frames, consumed, c = parse_binary(data)
    assert frames["seq"].tolist() == [0, 4, 5]
    assert frames["offset"].tolist() == [3, 83, 103]
    assert (c.bad_header, c.crc_errors, c.resyncs) == (2, 1, 2)
    assert consumed == len(data) - 1
    assert c.junk_bytes == 3 + 60


def test_parse_ascii_counts_each_defect() -> None:
    good = [line(k, 10 * k) for k in range(6)]
    bad_sum = good[1][:-4] + (b"00" if good[1][-4:-2] != b"00" else b"11") + b"\r\n"
    out_of_range = b"$GYR,70000,1,2,3,4,5*%02X\r\n" % functools.reduce(operator.xor, b"GYR,70000,1,2,3,4,5")
    data = (
        b"noise"
        + good[0]
        + bad_sum
        + b"$GYR,2,20"  # torn: the next `$` comes first
        + good[2]
        + b"$GPGGA,1,2*00\r\n"  # another talker: malformed for us
        + out_of_range
        + good[3]
        + b"$"
        + b"x" * (MAX_ASCII_LINE + 5)
        + good[4]
        + good[5].lower()  # lowercase hex is accepted ("gyr" is not)
    )
    frames, consumed, c = parse_ascii(data)
    assert frames["seq"].tolist() == [0, 2, 3, 4]
    assert (c.checksum_errors, c.malformed, c.overlong_lines) == (1, 4, 1)
    assert consumed == len(data)
    assert c.resyncs == 4
    lower_hex = good[5][:-4] + good[5][-4:-2].lower() + b"\r\n"
    assert parse_ascii(lower_hex)[0]["seq"].tolist() == [5]


def test_parse_ascii_waits_for_an_incomplete_record() -> None:
    rec = line(9)
    for k in range(1, len(rec)):
        frames, consumed, c = parse_ascii(b"ab" + rec[:k])
        assert (len(frames), consumed, c.junk_bytes, c.malformed) == (0, 2, 2, 0), k
    assert parse_ascii(b"ab" + rec)[0]["seq"].tolist() == [9]


# ----------------------------------------------------------------------------- decoder


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_decoder_flags_gap_duplicate_out_of_order(fmt: WireFormat) -> None:
    enc = ENCODERS[fmt]
    seqs = [1, 2, 3, 3, 6, 7, 4, 8, 9]
    times = [10, 20, 30, 30, 60, 70, 40, 70, 90]
    data = b"".join(enc(s, t) for s, t in zip(seqs, times, strict=True))
    for chunk in (len(data), 1, 7):
        d = StreamDecoder(fmt)
        block = SampleBlock.concat([d.feed(data[k : k + chunk]) for k in range(0, len(data), chunk)])
        c = d.finish()
        dup, gap, ooo = SampleFlag.DUPLICATE, SampleFlag.GAP_BEFORE, SampleFlag.OUT_OF_ORDER
        assert block.flags.tolist() == [TV, TV, TV, TV | dup, TV | gap, TV, TV | dup, TV | ooo, TV]
        assert (c.duplicates, c.seq_gaps, c.samples_missing, c.out_of_order) == (2, 1, 2, 1)
        assert block.seq.tolist() == seqs


def test_decoder_unwraps_many_wraps_in_small_and_large_blocks() -> None:
    n = 200_000  # three sequence wraps; time step 30 ms wraps the u32 clock once
    seq = np.arange(n) + 60000
    t = np.arange(n, dtype=np.int64) * 30_000 + 2**32 - 10**6
    data = encode_binary_many(seq, t, np.full((n, 3), 2048), np.full(n, 2048))
    for chunk in (len(data), 20 * 31 + 3):
        d = StreamDecoder()
        block = SampleBlock.concat([d.feed(data[k : k + chunk]) for k in range(0, len(data), chunk)])
        np.testing.assert_array_equal(block.seq, seq)
        np.testing.assert_array_equal(block.t_us, t)
        assert d.finish() == DecoderCounters(frames=n)


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_finish_reports_a_torn_frame(fmt: WireFormat) -> None:
    rec = ENCODERS[fmt](1)
    d = StreamDecoder(fmt)
    assert len(d.feed(rec + rec[:5])) == 1
    assert d.pending_bytes == 5
    c = d.finish()
    assert (c.truncated_at_eof, c.junk_bytes, d.pending_bytes) == (1, 5, 0)
    assert d.finish().truncated_at_eof == 1  # nothing more to report


# ----------------------------------------------------------------------------- golden files

GOLDEN_CASES = sorted(p.stem for p in GOLDEN.glob("*.json"))


def test_golden_set_is_complete() -> None:
    cases = {"good", "bad_crc", "torn", "junk_prefix", "eof_mid_frame", "seq_gap", "time_wrap",
             "one_gyro", "two_gyro", "fitted_mismatch"}
    assert set(GOLDEN_CASES) == {f"{f}_{c}" for f in ("binary", "ascii") for c in cases}


@pytest.mark.parametrize("stem", GOLDEN_CASES)
@pytest.mark.parametrize("chunk", [0, 1, 7, 19])
def test_golden(stem: str, chunk: int) -> None:
    exp = json.loads((GOLDEN / f"{stem}.json").read_text())
    data = (GOLDEN / f"{stem}.bin").read_bytes()
    assert len(data) == exp["bytes"]
    d = StreamDecoder(WireFormat(exp["format"]))
    step = chunk or len(data)
    block = SampleBlock.concat([d.feed(data[k : k + step]) for k in range(0, len(data), step)])
    # the three-gyro files predate the axes_mismatch counter (and must not change): 0 there
    assert d.finish().as_dict() == {"axes_mismatch": 0, **exp["counters"]}
    assert d.axes == tuple(exp.get("axes", (0, 1, 2)))
    s = exp["samples"]
    assert block.seq.tolist() == s["seq"]
    assert block.t_us.tolist() == s["t_us"]
    assert block.flags.tolist() == s["flags"]
    # null = a channel that is not fitted (NaN, never a number)
    want = np.array(s["rate_rad_s"], dtype=np.float64).reshape(-1, 3)
    assert (np.isnan(block.rate_rad_s) == np.isnan(want)).all()
    np.testing.assert_allclose(block.rate_rad_s, want, atol=1e-12, rtol=0)
    np.testing.assert_allclose(block.temp_c, s["temp_c"], atol=1e-9, rtol=0)
    # and the counts on the wire are the ones the JSON names
    parse = parse_binary if exp["format"] == "binary" else parse_ascii
    frames = parse(data)[0]
    assert frames["counts"].tolist() == s["counts"]
    assert frames["temp"].tolist() == s["temp_count"]
    assert frames["absent"].tolist() == s.get("absent", [0] * len(s["seq"]))


# ----------------------------------------------------------------------------- properties

# Garbage that cannot hide a good frame: no sync / start marker bytes at all for the exact
# resync property (a garbage byte sequence that *ends* in a sync + header prefix is
# covered by the long random run and the fuzz against the reference decoder).
garbage_bin = st.binary(max_size=45)
garbage_ascii = st.binary(max_size=120)


def _assemble(fmt: WireFormat, garbage: list[bytes]) -> tuple[bytes, list[int], int]:
    enc = ENCODERS[fmt]
    parts: list[bytes] = []
    seqs: list[int] = []
    resyncs = 0
    for k, g in enumerate(garbage[:-1]):
        parts.append(g)
        if g:
            resyncs += 1
        parts.append(enc(k, 1000 * k, (2048 + k, 2000, 2100)))
        seqs.append(k)
    parts.append(garbage[-1])
    return b"".join(parts), seqs, resyncs


@pytest.mark.parametrize("fmt", list(WireFormat))
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_garbage_between_frames_never_hides_a_frame(fmt: WireFormat, data: st.DataObject) -> None:
    gen = garbage_bin if fmt is WireFormat.BINARY else garbage_ascii
    garbage = data.draw(st.lists(gen, min_size=1, max_size=12))
    stream, seqs, resyncs = _assemble(fmt, garbage)
    block, c = decode(stream, fmt)
    assert block.seq.tolist() == seqs  # every good frame, nothing else
    assert c.frames == len(seqs)
    assert c.junk_bytes == sum(len(g) for g in garbage)
    assert c.resyncs == resyncs
    assert c.seq_gaps == c.duplicates == c.out_of_order == 0


@pytest.mark.parametrize("fmt", list(WireFormat))
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_any_split_gives_the_same_decode(fmt: WireFormat, data: st.DataObject) -> None:
    gen = garbage_bin if fmt is WireFormat.BINARY else garbage_ascii
    garbage = data.draw(st.lists(gen, min_size=1, max_size=8))
    stream, _, _ = _assemble(fmt, garbage)
    # torn / flipped copies make the stream harder
    if data.draw(st.booleans()):
        cut = data.draw(st.integers(0, len(stream)))
        stream = stream[:cut] + stream[max(0, cut - 30) :]
    if stream and data.draw(st.booleans()):
        pos = data.draw(st.integers(0, len(stream) - 1))
        flipped = bytearray(stream)
        flipped[pos] ^= 1 << data.draw(st.integers(0, 7))
        stream = bytes(flipped)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    whole, cw = decode(stream, fmt)
    d = StreamDecoder(fmt)
    bounds = [0, *cuts, len(stream)]
    pieces = [d.feed(stream[a:b]) for a, b in zip(bounds, bounds[1:], strict=False)]
    split = SampleBlock.concat(pieces)
    assert d.finish() == cw
    for col in ("t_us", "seq", "flags", "rate_rad_s", "temp_c"):
        np.testing.assert_array_equal(getattr(split, col), getattr(whole, col))


# ----------------------------------------------------------------------------- long random run

_KINDS = np.array([0, 1, 2, 3, 4])  # good, junk, torn, bit-flip, splice
_P = [0.5, 0.15, 0.15, 0.1, 0.1]


def _batch(rng: np.random.Generator, n: int, seq0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n pieces: (stream bytes, piece start offsets, piece kinds); good frames carry seq
    seq0, seq0 + 1, ... and time 10 ms * seq (so both wrap during the run)."""
    kind = rng.choice(_KINDS, n, p=_P)
    good = kind == 0
    seq = rng.integers(0, 2**16, n)
    seq[good] = seq0 + np.arange(int(good.sum()))
    t = rng.integers(0, 2**32, n)
    t[good] = seq[good] * 10_000
    counts = rng.integers(0, 4096, (n, 3))
    base = np.frombuffer(encode_binary_many(seq, t, counts, rng.integers(0, 4096, n)), np.uint8).reshape(n, 20)
    m = np.zeros((n, 30), np.uint8)
    m[:, :20] = base
    length = np.full(n, 20)
    junk = kind == 1
    m[junk] = rng.integers(0, 256, (int(junk.sum()), 30), dtype=np.uint8)
    sprinkle = junk & (rng.random(n) < 0.5)  # give junk plenty of false syncs
    at = rng.integers(0, 28, n)
    m[sprinkle, at[sprinkle]] = 0xA5
    m[sprinkle, at[sprinkle] + 1] = 0x5A
    length[junk] = rng.integers(1, 31, int(junk.sum()))
    torn = kind == 2
    length[torn] = rng.integers(1, 20, int(torn.sum()))
    flip = np.flatnonzero(kind == 3)
    bit = rng.integers(16, 160, flip.size)  # bytes 2..19
    m[flip, bit // 8] ^= (1 << (bit % 8)).astype(np.uint8)
    spl = np.flatnonzero(kind == 4)
    k = rng.integers(5, 20, spl.size)  # k = 4 would copy the other frame whole
    other = base[rng.integers(0, n, spl.size)]
    cols = np.arange(20)
    tail = cols[None, :] >= k[:, None]
    rows = m[spl, :20]
    rows[tail] = other[tail]
    m[spl, :20] = rows
    mask = np.arange(30)[None, :] < length[:, None]
    offsets = np.concatenate(([0], np.cumsum(length)[:-1]))
    return m[mask], offsets, kind


def _remove_false_frames(stream: np.ndarray, offsets: np.ndarray, kind: np.ndarray) -> None:
    """A damaged piece plus its neighbours can pass CRC-16 by chance (1 in 65536): blank
    such pieces so the expected frame list is exact.  Checked with binascii.crc_hqx."""
    good_starts = set(offsets[kind == 0].tolist())
    ends = np.append(offsets[1:], stream.size)
    while True:
        a = stream
        cand = np.flatnonzero((a[:-1] == 0xA5) & (a[1:] == 0x5A))
        cand = cand[cand + 20 <= a.size]
        cand = cand[(a[cand + 2] == 1) & (a[cand + 3] == 14)]
        raw = a.tobytes()
        false = [
            p
            for p in cand.tolist()
            if p not in good_starts and binascii.crc_hqx(raw[p + 2 : p + 18], 0xFFFF) == raw[p + 18] | raw[p + 19] << 8
        ]
        if not false:
            return
        for p in false:
            piece = int(np.searchsorted(offsets, p, side="right") - 1)
            assert kind[piece] != 0
            stream[offsets[piece] : ends[piece]] = 0


def test_long_random_run_never_raises_and_counts_exactly() -> None:
    rng = np.random.default_rng(20240601)
    pieces_total = 0
    seq0 = 0
    d = StreamDecoder()  # one continuous stream: seq wraps 7 times, time once
    for batch_no in range(10):
        n = 100_000
        stream, offsets, kind = _batch(rng, n, seq0)
        stream = np.concatenate((stream, np.zeros(20, np.uint8)))  # settle the last candidate
        _remove_false_frames(stream, offsets, kind)
        raw = stream.tobytes()
        ngood = int((kind == 0).sum())
        before = d.counters
        blocks = []
        pos = 0
        while pos < len(raw):  # random read sizes: both parser paths and every boundary
            step = int(rng.integers(1, 40_000))
            blocks.append(d.feed(raw[pos : pos + step]))
            pos += step
        assert d.pending_bytes == 0  # the zero tail settled every candidate
        after = d.counters
        c = DecoderCounters(**{k: v - before.as_dict()[k] for k, v in after.as_dict().items()})
        block = SampleBlock.concat(blocks)
        assert c.frames == len(block) == ngood
        np.testing.assert_array_equal(block.seq, seq0 + np.arange(ngood))
        np.testing.assert_array_equal(block.t_us, block.seq * 10_000)
        assert c.seq_gaps == c.duplicates == c.out_of_order == c.truncated_at_eof == 0
        assert c.junk_bytes == len(raw) - 20 * ngood
        # Every sync not inside a good frame is examined once: bad header or bad CRC.
        a = stream
        good = offsets[kind == 0]
        cand = np.flatnonzero((a[:-1] == 0xA5) & (a[1:] == 0x5A))
        k = np.searchsorted(good, cand, side="right") - 1
        inside = (k >= 0) & (cand > good[np.maximum(k, 0)]) & (cand < good[np.maximum(k, 0)] + 20)
        examined = cand[~inside & ~np.isin(cand, good)]
        # rate-sample types: 0x01 with a not-fitted channel mask 0..6 in bits 4-6
        header_ok = np.isin(a[examined + 2], [0x01 | (m << 4) for m in range(7)]) & (a[examined + 3] == 14)
        assert c.bad_header == int((~header_ok).sum())
        assert c.crc_errors == int(header_ok.sum())
        # the previous batch's zero tail is junk before this batch's first frame
        prev_end = np.concatenate(([0 if batch_no == 0 else -1], good[:-1] + 20))
        assert c.resyncs == int((good != prev_end).sum())
        pieces_total += n
        seq0 += ngood
    assert pieces_total >= 1_000_000
    assert d.finish().truncated_at_eof == 0


def test_long_random_ascii_run_never_raises() -> None:
    rng = np.random.default_rng(77)
    # a gyro field may be empty (a channel that is not fitted)
    rx = re.compile(rb"\$(GYR,\d{1,5},\d{1,10},\d{0,5},\d{0,5},\d{0,5},\d{1,5})\*([0-9A-Fa-f]{2})\r\n")
    parts: list[bytes] = []
    expect: list[int] = []
    s = 0
    for kind in rng.choice(_KINDS, 100_000, p=_P).tolist():
        rec = line(s, 1000 * s, (int(rng.integers(0, 4096)), 7, 8))
        if kind == 0:
            parts.append(rec)
            expect.append(s)
            s += 1
            continue
        if kind == 1:
            bad = rng.bytes(int(rng.integers(1, 40)))
        elif kind == 2:
            bad = rec[: rng.integers(1, len(rec) - 1)]
        elif kind == 3:
            b = bytearray(rec)
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            bad = bytes(b)
        else:
            other = line(int(rng.integers(0, 65536)), int(rng.integers(0, 2**32)), (1, 2, 3))
            cut = int(rng.integers(1, min(len(rec), len(other))))
            bad = rec[:cut] + other[cut:]
        m = rx.search(bad)
        if m and functools.reduce(operator.xor, m.group(1)) == int(m.group(2), 16):
            bad = b"\x00" * len(bad)  # a splice that is a valid record by chance
        parts.append(bad)
    parts.append(b"\r\n")
    raw = b"".join(parts)
    d = StreamDecoder(WireFormat.ASCII)
    blocks = [d.feed(raw[k : k + 4096]) for k in range(0, len(raw), 4096)]
    c = d.finish()
    block = SampleBlock.concat(blocks)
    assert block.seq.tolist() == expect
    assert c.frames == len(expect)
    assert c.seq_gaps == c.duplicates == 0


# ----------------------------------------------------------------------------- boards with fewer gyros


def _crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit, as the C code in docs/serial-protocol.md (an independent
    reference for the worked examples)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@pytest.mark.parametrize(("counts", "hexes", "crc"), [
    ((2048, None, None), "a5 5a 61 0e 34 12 ef cd ab 89 00 08 00 00 00 00 66 08 74 c7", 0xC774),
    ((2048, None, 3072), "a5 5a 21 0e 34 12 ef cd ab 89 00 08 00 00 00 0c 66 08 3d 3e", 0x3E3D),
])
def test_fewer_gyros_worked_examples(counts: tuple[int | None, ...], hexes: str, crc: int) -> None:
    f = encode_binary(0x1234, 0x89ABCDEF, counts, 2150)  # type: ignore[arg-type]
    assert f.hex(" ") == hexes  # docs/serial-protocol.md, "Boards with fewer gyros"
    mask = sum(1 << a for a, c in enumerate(counts) if c is None)
    assert f[2] == 0x01 | mask << 4
    assert _crc_bitwise(f[2:18]) == crc == f[18] | f[19] << 8
    block, c = decode(f)
    want = [np.nan if v is None else (v * 5.0 / 4096 - 2.5) / 0.005 * np.pi / 180 for v in counts]
    np.testing.assert_allclose(block.rate_rad_s[0], want, atol=1e-12)
    assert block.flags.tolist() == [TV]  # not fitted is no defect: no NOT_FINITE, no saturation
    assert c.saturated == c.axes_mismatch == 0 and c.frames == 1


def test_fewer_gyros_ascii_examples() -> None:
    one = encode_ascii(0x1234, 0x89ABCDEF, (2048, None, None), 2150)
    two = encode_ascii(0x1234, 0x89ABCDEF, (2048, None, 3072), 2150)
    assert one == b"$GYR,4660,2309737967,2048,,,2150*43\r\n"
    assert two == b"$GYR,4660,2309737967,2048,,3072,2150*45\r\n"
    for rec in (one, two):
        assert int(rec[-4:-2], 16) == functools.reduce(operator.xor, rec[1 : rec.index(b"*")])
    later = encode_ascii(0x1235, 0x89ABCDEF + 1000, (2048, None, 3072), 2150)  # the next sample, x and z
    block, c = decode(one + later, WireFormat.ASCII)
    assert c.frames == 2 and c.axes_mismatch == 1  # the second record disagrees with the first
    assert np.isnan(block.rate_rad_s[:, 1:]).all() and block.rate_rad_s[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert block.flags.tolist() == [TV, TV]  # z of the x-only board: ignored, not a defect
    frames = parse_ascii(one + later)[0]
    assert frames["absent"].tolist() == [0b110, 0b010]
    assert frames["counts"].tolist() == [[2048, 0, 0], [2048, 0, 3072]]


def test_nothing_fitted_is_refused() -> None:
    with pytest.raises(ValueError, match="at least one"):
        encode_binary(0, 0, (None, None, None), 0)
    with pytest.raises(ValueError, match="at least one"):
        encode_ascii(0, 0, (None, None, None), 0)
    good = encode_binary(1, 0, (2048, None, None), 2048)
    bad = bytearray(good)
    bad[2] = 0x71  # the mask would say: nothing fitted
    bad[18:20] = struct.pack("<H", binascii.crc_hqx(bytes(bad[2:18]), 0xFFFF))  # even with a good CRC
    frames, _, c = parse_binary(bytes(bad) + good)
    assert c.bad_header == 1 and frames.shape[0] == 1
    rec = b"GYR,1,0,,,,2048"
    _, _, c = parse_ascii(b"$" + rec + b"*%02X\r\n" % functools.reduce(operator.xor, rec))
    assert c.malformed == 1 and c.frames == 0


@pytest.mark.parametrize("axes", [(0,), (1,), (2,), (0, 2), (0, 1), (1, 2), (0, 1, 2)])
def test_batch_encoder_with_fewer_gyros_matches_the_single_encoder_and_decodes(axes: tuple[int, ...]) -> None:
    rng = np.random.default_rng(sum(axes) + len(axes))
    n = 100
    seq, t = np.arange(n), 1000 * np.arange(n)
    c = rng.integers(900, 3200, (n, 3))  # inside +-300 deg/s: no saturation on a fitted channel
    tc = rng.integers(0, 4096, n)
    one = b"".join(encode_binary(int(s), int(tt), [int(v) if a in axes else None for a, v in enumerate(cc)], int(k))
                   for s, tt, cc, k in zip(seq, t, c, tc, strict=True))
    many = encode_binary_many(seq, t, c, tc, axes)
    assert many == one
    # the parser and the reference scanner, every split
    assert (parse_binary_scan(many)[0] == parse_binary(many)[0]).all()
    d = StreamDecoder()
    block = SampleBlock.concat([d.feed(many[k : k + 37]) for k in range(0, len(many), 37)])
    assert d.axes == axes and d.counters.axes_mismatch == 0
    adc = AdcModel()
    for a in range(3):
        if a in axes:
            np.testing.assert_allclose(block.rate_rad_s[:, a], adc.counts_to_rate(c[:, a]), atol=1e-12)
        else:
            assert np.isnan(block.rate_rad_s[:, a]).all()
    assert not (block.flags & np.uint32(SampleFlag.NOT_FINITE | SampleFlag.SATURATED_X | SampleFlag.SATURATED_Y
                                        | SampleFlag.SATURATED_Z)).any()


def test_a_board_channel_missing_from_a_frame_is_a_counted_defect() -> None:
    xz = [encode_binary(k, 1000 * k, (2048, None, 2048 + k), 2048) for k in range(6)]
    x_only = encode_binary(6, 6000, (2100, None, None), 2048)
    block, c = decode(b"".join(xz) + x_only + encode_binary(7, 7000, (2048, 2048, 2048), 2048))
    assert c.axes_mismatch == 2
    nf = int(SampleFlag.NOT_FINITE)
    assert block.flags.tolist() == [TV] * 6 + [TV | nf, TV]  # z lost: defect; y extra: ignored
    assert np.isnan(block.rate_rad_s[6, 2]) and np.isfinite(block.rate_rad_s[6, 0])
    assert np.isnan(block.rate_rad_s[:, 1]).all()  # the board has no y: never a value
