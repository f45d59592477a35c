"""The ADXRS300 decoder (StreamDecoder over the compiled gyrod.drivers.adxrs300.serial_kernel)
against an independent Python reference decoder (tests/adxrs300_reference.py): the same samples
(bit for bit), flags and counters for the same bytes in the same pieces.  The golden files are
checked in tests/test_adxrs300_protocol.py.

References: the reference decoder and the emulator's encoder output (its counts known).
Inputs: the emulator's bytes of a simulated and of a real recording, bytes through a real pty, and
seeded fuzz (junk, torn records, bit flips, splices, sequence and time defects) in more than
10^5 random pieces.  Boards with one or two gyros: every fitted subset, binary type
bytes 0x?1 and every other type byte (with a good CRC), ascii empty fields and the near-records
they allow, and seeded fuzz of x, xz and xyz boards whose frames sometimes claim another fitted
set, or change it for good mid-stream (``axes_mismatch``, ``NOT_FINITE``).
"""

from __future__ import annotations

import os
import select
import struct
import tty
from pathlib import Path

import numpy as np
import pytest
from adxrs300_reference import ReferenceDecoder

from gyrod.drivers.adxrs300 import (
    SAMPLE_TYPES,
    AdcModel,
    DecoderCounters,
    StreamDecoder,
    TempModel,
    WireFormat,
    crc16_ccitt_false,
    encode_ascii,
    encode_binary,
    nmea_checksum,
)
from gyrod.drivers.adxrs300.serial_kernel import (
    CARRY_BYTES,
    MIN_ASCII_RECORD,
    N_COUNTERS,
    SerialCounter,
    SerialFormat,
    SerialState,
    decode_serial,
    model_arrays,
    new_state,
    required_capacity,
)
from gyrod.lab.emulate import block_to_counts, encode_block
from gyrod.lab.hotpath_fuzz import pieces, serial_stream, split_points
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.samples import SampleBlock, SampleFlag


def _same_block(a: SampleBlock, b: SampleBlock) -> None:
    """Bit-for-bit equality of two blocks (floats compared as their bit patterns)."""
    assert len(a) == len(b)
    for name in ("t_us", "seq", "flags"):
        assert getattr(a, name).dtype == getattr(b, name).dtype
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.rate_rad_s.view(np.uint64), b.rate_rad_s.view(np.uint64), err_msg="rate_rad_s")
    np.testing.assert_array_equal(a.temp_c.view(np.uint64), b.temp_c.view(np.uint64), err_msg="temp_c")


def _run_both(fmt: WireFormat, parts: list[bytes], axes: tuple[int, ...] | None = None,
              **models: object) -> tuple[SampleBlock, DecoderCounters]:
    """Feed the same pieces to the reference and to StreamDecoder: the samples of every piece equal bit for bit,
    the counters, held bytes and board axes equal after every 8th piece and at the end (after
    finish); ``axes``, when given, the board axes both must have learnt.  Returns
    StreamDecoder's samples and final counters."""
    ref = ReferenceDecoder(fmt, **models)  # type: ignore[arg-type]
    hot = StreamDecoder(fmt, **models)  # type: ignore[arg-type]
    ref_blocks: list[SampleBlock] = []
    hot_blocks: list[SampleBlock] = []
    for k, p in enumerate(parts):
        a, b = ref.feed(p), hot.feed(p)
        ref_blocks.append(a)
        hot_blocks.append(b)
        checked = k % 8 == 0
        if len(a) != len(b) or (checked and (ref.counters != hot.counters or ref.pending_bytes != hot.pending_bytes
                                             or ref.axes != hot.axes)):
            pytest.fail(f"piece {k} ({len(p)} bytes): reference {len(a)} samples {ref.counters} axes {ref.axes}, "
                        f"StreamDecoder {len(b)} samples {hot.counters} axes {hot.axes}")
    assert ref.finish() == hot.finish()
    assert ref.axes == hot.axes
    if axes is not None:
        assert hot.axes == axes
    out = SampleBlock.concat(hot_blocks)
    _same_block(SampleBlock.concat(ref_blocks), out)
    return out, hot.counters


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_emulator_bytes_of_a_simulated_log(fmt: WireFormat) -> None:
    block = simulate_adxrs300(duration_s=60, rate_hz=200, seed=3)
    adc = AdcModel()
    data = encode_block(block, 65000, fmt, adc)  # the sequence wraps after 536 samples
    rng = np.random.default_rng(11)
    out, counters = _run_both(fmt, pieces(data, split_points(rng, len(data))))
    assert counters.frames == len(block) and counters.junk_bytes == 0 and counters.seq_gaps == 0
    np.testing.assert_array_equal(out.t_us, block.t_us)
    np.testing.assert_array_equal(out.seq, np.arange(65000, 65000 + len(block)))
    counts, _ = block_to_counts(block, adc, TempModel())
    # the ADC model's own formula rounds differently: equal to 1e-12 rad/s, not bit for bit
    np.testing.assert_allclose(out.rate_rad_s, adc.counts_to_rate(counts), rtol=0, atol=1e-12)


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_emulator_bytes_of_a_real_recording(shared_data: Path, fmt: WireFormat) -> None:
    from gyrod.replay import load_log

    log = load_log(shared_data / "adis16405" / "imu1_gyro_first60min_100hz.csv")
    block = log.samples.slice(0, 20_000)
    data = encode_block(block, 0, fmt, AdcModel())
    rng = np.random.default_rng(12)
    out, counters = _run_both(fmt, pieces(data, split_points(rng, len(data))))
    assert counters.frames == len(block)
    np.testing.assert_array_equal(out.t_us, block.t_us)


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_seeded_fuzz_in_random_pieces(fmt: WireFormat) -> None:
    """Random junk, torn and spliced records, bit flips and sequence / time defects, cut in
    random pieces: with the pieces of both formats together over 10^5 pieces (counted)."""
    rng = np.random.default_rng(2024 + int(fmt is WireFormat.ASCII))
    data = serial_stream(rng, fmt, 75_000 if fmt is WireFormat.BINARY else 45_000)
    cuts = split_points(rng, len(data))
    assert len(cuts) > 50_000
    _, c = _run_both(fmt, pieces(data, cuts))
    # the stream exercised every defect class of its format
    common = (c.junk_bytes, c.resyncs, c.seq_gaps, c.duplicates, c.out_of_order, c.saturated)
    assert min(common) > 0, c
    if fmt is WireFormat.BINARY:
        assert c.crc_errors > 0 and c.bad_header > 0, c
    else:
        assert c.checksum_errors > 0 and c.malformed > 0 and c.overlong_lines > 0, c


@pytest.mark.parametrize("fmt", list(WireFormat))
def test_fuzz_whole_and_single_bytes(fmt: WireFormat) -> None:
    rng = np.random.default_rng(77)
    data = serial_stream(rng, fmt, 400)
    whole, c_whole = _run_both(fmt, [data])
    single, c_single = _run_both(fmt, [data[k : k + 1] for k in range(len(data))])
    _same_block(whole, single)
    assert c_whole == c_single


def test_other_adc_and_temperature_models() -> None:
    models = (AdcModel(bits=16, vref_v=3.3, null_v=1.65, sensitivity_v_per_dps=0.002, rail_margin_counts=40,
                       range_dps=150.0),
              AdcModel(rail_margin_counts=3), AdcModel(bits=10, range_dps=75.0))
    temp = TempModel(bits=16, vref_v=3.3, v_at_25c=1.2, v_per_k=0.01)
    rng = np.random.default_rng(5)
    data = serial_stream(rng, WireFormat.BINARY, 3000)
    _, c = _run_both(WireFormat.BINARY, pieces(data, split_points(rng, len(data))), adc_models=models,
                     temp_model=temp)
    assert c.saturated > 0


def test_a_real_pty_in_the_chunks_it_delivers() -> None:
    """Frames written to a pty master in bursts, read from the raw-mode slave in whatever
    pieces the kernel hands over, decoded by both."""
    rng = np.random.default_rng(9)
    data = serial_stream(rng, WireFormat.BINARY, 4000)
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(slave, False)
    got: list[bytes] = []
    try:
        view = memoryview(data)
        while view or select.select([slave], [], [], 0.2)[0]:
            if view:
                n = os.write(master, view[: int(rng.integers(1, 700))])
                view = view[n:]
            while select.select([slave], [], [], 0)[0]:
                got.append(os.read(slave, 4096))
    finally:
        os.close(master)
        os.close(slave)
    assert b"".join(got) == data
    assert len(got) > 10
    _run_both(WireFormat.BINARY, got)


def test_kernel_refuses_too_small_outputs_and_leaves_state_alone() -> None:
    lo_hi, model = model_arrays()
    state = new_state()
    counters = np.zeros(N_COUNTERS, np.int64)
    frames = b"".join(encode_binary(k, 1000 * k, [2048, 2048, 2048], 2100) for k in range(5))
    work = np.zeros(CARRY_BYTES + len(frames), np.uint8)
    work[: len(frames)] = np.frombuffer(frames, np.uint8)

    def outs(rows: int) -> tuple[np.ndarray, ...]:
        return (np.zeros(rows, np.int64), np.zeros(rows, np.int64), np.zeros((rows, 4), np.uint16),
                np.zeros((rows, 3)), np.zeros(rows), np.zeros(rows, np.uint32))

    fmt = int(SerialFormat.BINARY)
    assert decode_serial(work, len(frames), fmt, state, lo_hi, model, *outs(4), counters) == -1
    assert decode_serial(work[:60], len(frames), fmt, state, lo_hi, model, *outs(5), counters) == -1
    assert state.tolist() == new_state().tolist() and not counters.any()
    assert decode_serial(work, len(frames), fmt, state, lo_hi, model, *outs(5), counters) == 5
    assert state[SerialState.LAST_SEQ] == 4 and counters[0] == 5 and state[SerialState.PENDING] == 0


def test_one_compiled_signature_per_kernel() -> None:
    """StreamDecoder and the parsers hand the kernels the same array types every call
    (writable, C-contiguous), so each compiles once (the tests above add no second signature)."""
    from gyrod.drivers.adxrs300 import serial_kernel as k

    for fn in (k.decode_serial, k.finish_serial, k.parse_frames):
        assert len(fn.signatures) <= 1, (fn, fn.signatures)


# ----------------------------------------------------------------------------- boards with fewer gyros

_SUBSETS = [(0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2)]
_BOARDS = [(0,), (0, 2), (0, 1, 2)]
_BOARD_IDS = ["x", "xz", "xyz"]
_NOT_FINITE = int(SampleFlag.NOT_FINITE)
_TEMP_VALID = int(SampleFlag.TEMP_VALID)
_SAT = [int(SampleFlag.saturated(a)) for a in range(3)]
_NOT_SAMPLE_TYPES = sorted(set(range(256)) - SAMPLE_TYPES)
_BIN_SPICE = np.array([0xA5, 0x5A, 0xA5, 0x5A, 0x01, 0x11, 0x21, 0x61, 0x71, 0x0E], np.uint8)
_ASCII_SPICE = np.frombuffer(b"$$\r\n*,,,,GYR0123456789", np.uint8)


def _mask(axes: tuple[int, ...]) -> int:
    """Not-fitted mask (bit 0 x, 1 y, 2 z) of a board with these fitted channels."""
    return sum(1 << a for a in range(3) if a not in axes)


def _binary_frame(type_byte: int, seq: int, t_us: int, counts: list[int], temp: int) -> bytes:
    """A binary frame with any type byte and any counts (also on channels the type byte says
    are not fitted), length 14 and a good CRC; seq and t_us wrapped."""
    body = struct.pack("<BBHIHHHH", type_byte, 14, seq % 65536, t_us % (1 << 32), *counts, temp)
    return b"\xa5\x5a" + body + struct.pack("<H", crc16_ccitt_false(body))


def _ascii_line(fields: list[str], bad_checksum: bool = False) -> bytes:
    """``$GYR,<fields>*HH\\r\\n`` with the fields as given (empty ones too); the checksum
    right or, with ``bad_checksum``, wrong."""
    body = ("GYR," + ",".join(fields)).encode("ascii")
    return b"$" + body + b"*%02X\r\n" % (nmea_checksum(body) ^ (0x5A if bad_checksum else 0))


def _junk(rng: np.random.Generator, fmt: WireFormat) -> bytes:
    raw = rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8)
    spice = _BIN_SPICE if fmt is WireFormat.BINARY else _ASCII_SPICE
    pick = rng.random(raw.shape[0]) < 0.4
    raw[pick] = spice[rng.integers(0, spice.shape[0], int(np.count_nonzero(pick)))]
    return raw.tobytes()


def _refused(rng: np.random.Generator, fmt: WireFormat, seq: int, t_us: int) -> bytes:
    """A near-record of the mask that must be refused: binary a frame with a good CRC whose
    type byte is no rate sample (0x71, 0x81, 0x02 ...: bad_header); ascii all three count
    fields empty, seq, time or temperature empty (malformed), or empty fields with a wrong
    checksum."""
    if fmt is WireFormat.BINARY:
        t = _NOT_SAMPLE_TYPES[int(rng.integers(0, len(_NOT_SAMPLE_TYPES)))]
        return _binary_frame(t, seq, t_us, [2048, 2048, 2048], 2100)
    f = [str(seq % 65536), str(t_us % (1 << 32)), "2048", "", "", "2100"]
    k = int(rng.integers(0, 5))
    if k == 0:
        f[2] = ""
    elif k < 4:
        f[(0, 1, 5)[k - 1]] = ""
    return _ascii_line(f, bad_checksum=k == 4)


def _fitted_stream(rng: np.random.Generator, fmt: WireFormat, n_records: int, board: tuple[int, ...], *,
                   p_other: float = 0.05, switch_at: int | None = None) -> bytes:
    """``n_records`` records of a board with the fitted channels ``board`` (the first record
    clean, so it is the board both decoders learn).  Each later record claims another fitted
    set with probability ``p_other``, and from record ``switch_at`` on the board is another
    one for good (a reflashed board).  Defects, as ``serial_stream`` in smaller doses: junk
    rich in sync, type and marker bytes, bit flips, torn records, the near-records of
    :func:`_refused`, sequence gaps and repeats, time steps back, rails and out-of-range
    counts; binary frames sometimes carry counts on channels not fitted (never read)."""
    parts: list[bytes] = []
    seq = int(rng.integers(0, 1 << 16))
    t_us = int(rng.integers(0, 1 << 32))
    fitted = board
    others = [s for s in _SUBSETS if s != board]
    for k in range(n_records):
        if k == switch_at:
            fitted = others[int(rng.integers(0, len(others)))]
        axes = _SUBSETS[int(rng.integers(0, 7))] if k and rng.random() < p_other else fitted
        r = rng.random()
        if k == 0 or r < 0.92:
            seq += 1
        elif r < 0.96:
            seq += int(rng.integers(2, 30))
        else:
            seq -= int(rng.integers(0, 3))
        t_us += 1000 if k == 0 or rng.random() < 0.97 else -int(rng.integers(0, 3000))
        r = rng.random()
        if r < 0.85:
            counts = [int(v) for v in np.clip(2048 + rng.normal(0, 300, 3), 0, 4095)]
        elif r < 0.95:
            counts = [int(rng.choice([0, 4095, 800, 3300, 2048])) for _ in range(3)]
        else:
            counts = [int(v) for v in rng.integers(0, 1 << 16, 3)]
        temp = int(rng.integers(2000, 2300))
        if fmt is WireFormat.BINARY:
            sent = counts if rng.random() < 0.1 else [c if a in axes else 0 for a, c in enumerate(counts)]
            rec = _binary_frame(0x01 | _mask(axes) << 4, seq, t_us, sent, temp)
        else:
            rec = _ascii_line([str(seq % 65536), str(t_us % (1 << 32)),
                               *(str(c) if a in axes else "" for a, c in enumerate(counts)), str(temp)])
        r = rng.random() if k else 1.0
        if r < 0.03:  # bit flip
            b = bytearray(rec)
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
            rec = bytes(b)
        elif r < 0.05:  # torn: the next record follows at once
            rec = rec[: int(rng.integers(1, len(rec)))]
        elif r < 0.08:
            rec = _refused(rng, fmt, seq, t_us) + rec
        parts.append(rec)
        if k and rng.random() < 0.1:
            parts.append(_junk(rng, fmt))
    return b"".join(parts)


def _fitted_records(fmt: WireFormat, seq0: int, counts: np.ndarray, axes: tuple[int, ...]) -> bytes:
    """Clean records of a board with ``axes`` fitted, by the reference encoder (None for the
    channels not fitted), one per row of ``counts``."""
    enc = encode_binary if fmt is WireFormat.BINARY else encode_ascii
    return b"".join(enc(seq0 + k, 1000 * (seq0 + k), [int(c[a]) if a in axes else None for a in range(3)], 2100)
                    for k, c in enumerate(counts))


@pytest.mark.parametrize("fmt", list(WireFormat))
@pytest.mark.parametrize("axes", _SUBSETS, ids=["x", "y", "z", "xy", "xz", "yz", "xyz"])
def test_every_fitted_subset(fmt: WireFormat, axes: tuple[int, ...]) -> None:
    """A clean stream of a board with these gyros in random pieces: both decoders learn the
    axes, the channels not fitted are NaN in every sample and never flagged or counted
    (their wire count 0 is no rail), the fitted ones are saturated as the ADC model says."""
    rng = np.random.default_rng(300 + 2 * _SUBSETS.index(axes) + int(fmt is WireFormat.ASCII))
    counts = np.clip(2048 + rng.normal(0, 700, (500, 3)), 0, 4095).astype(np.int64)
    counts[rng.random((500, 3)) < 0.02] = 4095
    data = _fitted_records(fmt, 65400, counts, axes)  # the sequence wraps
    out, c = _run_both(fmt, pieces(data, split_points(rng, len(data))), axes=axes)
    assert c.frames == 500 and c.junk_bytes == 0 and c.axes_mismatch == 0 and c.seq_gaps == 0
    fitted = np.array([a in axes for a in range(3)])
    np.testing.assert_array_equal(np.isnan(out.rate_rad_s), np.broadcast_to(~fitted, (500, 3)))
    sat = AdcModel().saturated(counts) & fitted
    for a in range(3):
        np.testing.assert_array_equal((out.flags & _SAT[a]) != 0, sat[:, a])
    assert c.saturated == int(np.count_nonzero(sat.any(axis=1))) > 0
    assert not (out.flags & _NOT_FINITE).any() and (out.flags & _TEMP_VALID).all()


@pytest.mark.parametrize("fmt", list(WireFormat))
@pytest.mark.parametrize("board", _BOARDS, ids=_BOARD_IDS)
def test_fitted_set_fuzz_in_random_pieces(fmt: WireFormat, board: tuple[int, ...]) -> None:
    """Seeded fuzz of a board whose frames sometimes claim another fitted set and which is
    another board for good from 3/4 of the stream on, with junk, torn, flipped and refused
    records, in random pieces: equal to the reference, and NOT_FINITE exactly where a board
    channel is NaN."""
    rng = np.random.default_rng(500 + 2 * _BOARDS.index(board) + int(fmt is WireFormat.ASCII))
    n = 6000
    data = _fitted_stream(rng, fmt, n, board, switch_at=3 * n // 4)
    out, c = _run_both(fmt, pieces(data, split_points(rng, len(data))), axes=board)
    assert c.frames > 0.9 * n
    # the frames after the switch (those decoded) are all mismatches, most before it are not
    assert 0.9 * n // 4 < c.axes_mismatch < n // 4 + 0.1 * n, c
    common = (c.junk_bytes, c.resyncs, c.seq_gaps, c.duplicates, c.out_of_order, c.saturated)
    assert min(common) > 0, c
    if fmt is WireFormat.BINARY:
        assert c.crc_errors > 0 and c.bad_header > 0, c
    else:
        assert c.checksum_errors > 0 and c.malformed > 0, c
    off_board = [a for a in range(3) if a not in board]
    assert np.isnan(out.rate_rad_s[:, off_board]).all()
    lost = np.isnan(out.rate_rad_s[:, list(board)]).any(axis=1)
    np.testing.assert_array_equal((out.flags & _NOT_FINITE) != 0, lost)
    assert np.count_nonzero(lost) > 0.05 * n // 4


@pytest.mark.parametrize("fmt", list(WireFormat))
@pytest.mark.parametrize("board", _BOARDS, ids=_BOARD_IDS)
def test_fitted_fuzz_whole_and_single_bytes(fmt: WireFormat, board: tuple[int, ...]) -> None:
    rng = np.random.default_rng(700 + 2 * _BOARDS.index(board) + int(fmt is WireFormat.ASCII))
    data = _fitted_stream(rng, fmt, 300, board, p_other=0.2)
    whole, c_whole = _run_both(fmt, [data], axes=board)
    single, c_single = _run_both(fmt, [data[k : k + 1] for k in range(len(data))], axes=board)
    _same_block(whole, single)
    assert c_whole == c_single and c_whole.axes_mismatch > 0


@pytest.mark.parametrize("descending", [False, True])
def test_every_type_byte_with_a_good_crc(descending: bool) -> None:
    """One frame per type byte 0x00..0xFF (good length and CRC, counts on every channel):
    only 0x01 | m << 4, m 0..6, decodes; the first of them is the board (0x01 three gyros
    ascending, 0x61 x only descending), the other six are mismatches."""
    types = range(255, -1, -1) if descending else range(256)
    data = b"".join(_binary_frame(t, k, 1000 * k, [2100, 2000, 1900], 2100) for k, t in enumerate(types))
    for step in (len(data), 7, 1):
        out, c = _run_both(WireFormat.BINARY, [data[k : k + step] for k in range(0, len(data), step)],
                           axes=(0,) if descending else (0, 1, 2))
        assert c.frames == 7 and c.axes_mismatch == 6 and c.bad_header >= 249
        decoded = sorted(SAMPLE_TYPES, reverse=descending)
        absent = [t >> 4 for t in decoded]
        board = absent[0]
        nan = [[bool((m | board) >> a & 1) for a in range(3)] for m in absent]
        np.testing.assert_array_equal(np.isnan(out.rate_rad_s), nan)
        np.testing.assert_array_equal((out.flags & _NOT_FINITE) != 0, [bool(m & ~board & 7) for m in absent])


def test_ascii_empty_fields_and_the_records_they_make_malformed() -> None:
    """An x board's ascii records next to what the empty field allows and refuses."""
    lines = [
        _ascii_line(["1", "1000", "2048", "", "", "2100"]),  # x only: the board
        _ascii_line(["2", "2000", "", "", "", "2100"]),  # nothing fitted: malformed
        _ascii_line(["3", "3000", "2048", "", "", ""]),  # temperature empty: malformed
        _ascii_line(["", "4000", "2048", "", "", "2100"]),  # seq empty: malformed
        _ascii_line(["5", "", "2048", "", "", "2100"]),  # time empty: malformed
        _ascii_line(["6", "6000", "2048", "", "", "2100"], bad_checksum=True),  # checksum error
        _ascii_line(["7", "7000", "", "2048", "", "2100"]),  # y only: mismatch, x lost
        _ascii_line(["8", "8000", "0", "0", "0", "2100"]),  # three gyros: mismatch, x at a rail
        _ascii_line(["9", "9000", "002048", "", "", "2100"]),  # six digits: malformed
        _ascii_line(["10", "10000", "65536", "", "", "2100"]),  # out of range: malformed
        _ascii_line(["11", "11000", "4095", "", "", "2100"]),  # x at a rail
        _ascii_line(["12", "12000", "0", "", "", "0"]),  # the shortest kind of record
    ]
    data = b"".join(lines)
    for step in (len(data), 1, 5):
        out, c = _run_both(WireFormat.ASCII, [data[k : k + step] for k in range(0, len(data), step)], axes=(0,))
        assert (c.frames, c.malformed, c.checksum_errors, c.axes_mismatch, c.saturated) == (5, 6, 1, 2, 3)
        assert out.seq.tolist() == [1, 7, 8, 11, 12]
        np.testing.assert_array_equal(np.isnan(out.rate_rad_s[:, 0]), [False, True, False, False, False])
        assert np.isnan(out.rate_rad_s[:, 1:]).all()
        assert ((out.flags & _NOT_FINITE) != 0).tolist() == [False, True, False, False, False]


def test_finish_keeps_the_board() -> None:
    """finish() ends a stream but not the decoder: a later x-only stream on an xz decoder is
    a mismatch (z lost), as in the reference."""
    rng = np.random.default_rng(41)
    counts = np.clip(2048 + rng.normal(0, 200, (40, 3)), 0, 4095).astype(np.int64)
    first = _fitted_records(WireFormat.BINARY, 0, counts[:20], (0, 2))
    later = _fitted_records(WireFormat.BINARY, 20, counts[20:], (0,))
    ref, hot = ReferenceDecoder(), StreamDecoder()
    _same_block(ref.feed(first[:-5]), hot.feed(first[:-5]))
    ended = hot.finish()
    assert ref.finish() == ended and ended.truncated_at_eof == 1
    block = hot.feed(later)
    _same_block(ref.feed(later), block)
    assert ref.counters == hot.counters and hot.counters.axes_mismatch == 20
    assert hot.axes == ref.axes == (0, 2)
    assert ((block.flags & _NOT_FINITE) != 0).all()


def test_kernel_capacity_holds_the_shortest_ascii_records() -> None:
    """A one-gyro board's records can be 19 bytes (``$GYR,0,0,0,,,0*HH``): required_capacity
    counts that many rows and the kernel fills exactly them (a capacity from 21-byte records
    would be overrun)."""
    rec = b"".join(encode_ascii(k % 10, k % 10, [k % 10, None, None], k % 10) for k in range(300))
    assert len(rec) == 300 * MIN_ASCII_RECORD
    lo_hi, model = model_arrays()
    fmt = SerialFormat.ASCII
    rows = required_capacity(fmt, 0, len(rec))
    assert rows == 300

    def run(n_rows: int) -> tuple[int, np.ndarray]:
        state = new_state()
        counters = np.zeros(N_COUNTERS, np.int64)
        work = np.zeros(CARRY_BYTES + len(rec), np.uint8)
        work[: len(rec)] = np.frombuffer(rec, np.uint8)
        outs = (np.zeros(n_rows, np.int64), np.zeros(n_rows, np.int64), np.zeros((n_rows, 4), np.uint16),
                np.zeros((n_rows, 3)), np.zeros(n_rows), np.zeros(n_rows, np.uint32))
        return decode_serial(work, len(rec), int(fmt), state, lo_hi, model, *outs, counters), state

    assert run(rows - 1)[0] == -1
    n, state = run(rows)
    assert n == 300 and state[SerialState.BOARD_ABSENT] == 0b110


def test_counter_layout_is_the_decoder_counters() -> None:
    assert [c.name.lower() for c in SerialCounter] == list(DecoderCounters().as_dict())
    assert N_COUNTERS == len(DecoderCounters().as_dict())
